/* The proposer's hot loops (doraemon_replay/agent/proposer.py), compiled: the unprojection's
 * passes before and after the rotation (the rotation stays numpy's BLAS product), and the
 * corridor search of _pruned_extremes in one pass over the points instead of some forty
 * numpy passes over arrays of pairs.
 *
 * The corridor search: each point farther than 1.5 body radii gets a window of directions
 * around its bearing (wider than needed: a polynomial atan within 1e-5 rad, and asin(s)
 * bounded by 1.0946 s, inside a 2e-3 rad margin); each (point, direction) pair in it is
 * tested as numpy's dense formulas test it, and per direction the best ``along``
 * (computed elementwise) is kept; the pairs within CLOSE of that best are returned, and
 * numpy reads their exact values from the matrix product. Nearer points, and any point
 * with a coordinate that is not finite, come back as "near" for numpy's dense tests.
 *
 * Every value that decides or is returned is computed with the numpy expression's own IEEE
 * operations in the same order: the build turns FMA contraction off, so ``x * a - y * b``
 * rounds twice, as numpy's two ufuncs do. Only the window search (a superset either way)
 * is built for AVX2 beside the baseline and assumes no FP traps.
 *
 * The recorder's and the reader's: an RGB frame's PNG encoding (the Up filter and zlib, the
 * bytes of the numpy path) and decoding, and a segmentation frame's visible ids.
 *
 * No numpy headers: arrays come in through the buffer protocol, results go out as bytes or
 * into buffers the caller made.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <zlib.h>

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif
#ifndef M_PI_2
#define M_PI_2 1.57079632679489661923
#endif

/* The window search is built for AVX2 beside the baseline where GCC targets x86-64, and
 * assumes no FP traps (so its selects if-convert and it vectorises); elsewhere it is plain
 * C. Neither changes a value that decides or is returned: the window is a superset. The
 * cells' floor pass assumes no FP traps too (GCC vectorises floor only then): each add,
 * divide and floor is still IEEE's own, correctly rounded, so the values are the same. */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define WINDOW_SEARCH __attribute__((optimize("no-trapping-math"), target_clones("avx2", "default")))
#define VECTOR_PASS __attribute__((target_clones("avx2", "default")))
#else
#define WINDOW_SEARCH
#define VECTOR_PASS
#endif
#define FLOOR_PASS WINDOW_SEARCH

#define CLOSE 1e-12        /* relative: as proposer.CLOSE */
#define MARGIN 2e-3        /* rad: twice proposer.WINDOW_MARGIN, above the atan's error */
#define ASIN_SLOPE 1.0946  /* asin(s) <= 1.0946 s for 0 <= s <= 2/3 (asin(s) / s grows) */
#define MAX_SIDE (1 << 24) /* image sides and strides the kernels take (sizes cannot overflow) */
#define KEEP_PAIRS (1 << 20) /* pair buffers larger than this are freed after the call */

/* Scratch buffers, kept between calls: a fresh malloc of a few hundred KB is an mmap, and
 * its page faults cost more than the search. A call holds the GIL throughout and runs no
 * Python code while it uses them (its results are copied out before any object that the
 * garbage collector tracks is made), so no other call can use them meanwhile. */
static struct {
    Py_ssize_t cap_points, cap_pairs;
    int32_t *lo, *hi;
    double *l, *h;
    unsigned char *wraps;
    int64_t *point, *slot;
    double *value;
} scratch;

static int reserve_points(Py_ssize_t n) {
    if (n <= scratch.cap_points) return 0;
    Py_ssize_t cap = n + n / 2 + 1024;
    int32_t *lo = realloc(scratch.lo, (size_t)cap * sizeof(int32_t));
    if (lo) scratch.lo = lo;
    int32_t *hi = realloc(scratch.hi, (size_t)cap * sizeof(int32_t));
    if (hi) scratch.hi = hi;
    unsigned char *wraps = realloc(scratch.wraps, (size_t)cap);
    if (wraps) scratch.wraps = wraps;
    double *l = realloc(scratch.l, (size_t)cap * sizeof(double));
    if (l) scratch.l = l;
    double *h = realloc(scratch.h, (size_t)cap * sizeof(double));
    if (h) scratch.h = h;
    if (!lo || !hi || !wraps || !l || !h) return -1;
    scratch.cap_points = cap;
    return 0;
}

static int reserve_pairs(Py_ssize_t n) {
    if (n <= scratch.cap_pairs) return 0;
    Py_ssize_t cap = n + n / 2 + 4096;
    int64_t *point = realloc(scratch.point, (size_t)cap * sizeof(int64_t));
    if (point) scratch.point = point;
    int64_t *slot = realloc(scratch.slot, (size_t)cap * sizeof(int64_t));
    if (slot) scratch.slot = slot;
    double *value = realloc(scratch.value, (size_t)cap * sizeof(double));
    if (value) scratch.value = value;
    if (!point || !slot || !value) return -1;
    scratch.cap_pairs = cap;
    return 0;
}

static void release_large_pairs(void) {
    if (scratch.cap_pairs <= KEEP_PAIRS) return;
    free(scratch.point);
    free(scratch.slot);
    free(scratch.value);
    scratch.point = scratch.slot = NULL;
    scratch.value = NULL;
    scratch.cap_pairs = 0;
}

/* Whether every buffer is aligned for its element type (numpy's views need not be). */
static int aligned(const Py_buffer *b, size_t size) { return ((uintptr_t)b->buf % size) == 0; }

/* A point the window search leaves to numpy's dense tests: within 1.5 body radii, not
 * finite, or so far from 1 that its squared distance loses precision (the window's width
 * needs it). */
static inline int dense_point(double r2, double near_r2) {
    return !(r2 <= 1e300) | !(r2 >= 1e-290) | (r2 <= near_r2);
}

/* Each point's bearing window in direction bins, ``[l, h]`` unclipped, in a branch-free
 * pass (the bearing from a polynomial atan within 1e-5 rad; a dense point's is junk). */
WINDOW_SEARCH
static void bearings(const double *xy, Py_ssize_t n, double first, double inv_step,
                     double slope, double margin, double *l, double *h) {
    for (Py_ssize_t i = 0; i < n; i++) {
        double x = xy[2 * i], y = xy[2 * i + 1];
        double r2 = x * x + y * y;
        double ax = fabs(x), ay = fabs(y);
        double mn = ax < ay ? ax : ay, mx = ax < ay ? ay : ax;
        double z = mn / (mx > 0 ? mx : 1.0);
        double z2 = z * z;
        double a = z * (0.99997726 + z2 * (-0.33262347 + z2 * (0.19354346 + z2 * (-0.11643287
                      + z2 * (0.05265332 + z2 * -0.01172120)))));
        a = ay > ax ? M_PI_2 - a : a;
        a = x < 0 ? M_PI - a : a;
        a = y < 0 ? -a : a;
        double u = (a - first) * inv_step;
        double hb = slope / sqrt(r2 > 0 ? r2 : 1.0) + margin;
        l[i] = u - hb;
        h[i] = u + hb;
    }
}

/* ``[a, b]`` (direction bins, any doubles, NaN included) as whole directions inside the
 * fan [0, top]; *lo > *hi when none. */
static inline void clip_window(double a, double b, int32_t top, int32_t *lo, int32_t *hi) {
    double edge = (double)top + 1.0;
    a = a >= -1.0 ? (a <= edge ? a : edge) : -1.0;  /* in range before truncating; NaN: -1 */
    b = b >= -1.0 ? (b <= edge ? b : edge) : -1.0;
    int32_t li = (int32_t)a, hi_ = (int32_t)b;  /* truncated, then ceil and floor */
    li += (double)li < a;
    hi_ -= (double)hi_ > b;
    *lo = li < 0 ? 0 : li;
    *hi = hi_ > top ? top : hi_;
}

/* Each point's windows: ``[lo, hi]`` around its bearing, and for a bearing near +-pi
 * (``wraps``) the same window one period round either way, all clipped to the fan; dense
 * points get none and ``near`` set. ``l`` and ``h`` keep the unclipped window for the walk.
 * Returns the number of (point, direction) pairs in all the windows. */
static Py_ssize_t windows(const double *xy, Py_ssize_t n, double first, double inv_step,
                          double slope, double margin, double near_r2, int32_t top,
                          double period, double *l, double *h, int32_t *lo, int32_t *hi,
                          unsigned char *near, unsigned char *wraps) {
    bearings(xy, n, first, inv_step, slope, margin, l, h);
    Py_ssize_t total = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        double x = xy[2 * i], y = xy[2 * i + 1];
        int is_near = dense_point(x * x + y * y, near_r2);
        int32_t a, b;
        clip_window(l[i], h[i], top, &a, &b);
        int empty = is_near | (a > b);
        lo[i] = empty ? 1 : a;
        hi[i] = empty ? 0 : b;
        near[i] = (unsigned char)is_near;
        total += empty ? 0 : b - a + 1;
        int wrap = (!is_near) & ((l[i] < top - period + 1) | (h[i] > period - 1));
        wraps[i] = (unsigned char)wrap;
        if (wrap)
            for (int turn = -1; turn <= 1; turn += 2) {
                clip_window(l[i] + turn * period, h[i] + turn * period, top, &a, &b);
                total += a > b ? 0 : b - a + 1;
            }
    }
    return total;
}

/* Direction ``k`` against the point at (x, y): whether the pair passes numpy's dense tests
 * (the same operations), and its value (along for the floor, -along for obstacles). */
static inline int passes(double x, double y, double c, double s, int floor_pt, double radius,
                         double *value) {
    double perp = fabs(x * s - y * c);
    double along = x * c + y * s;
    *value = floor_pt ? along : -along;
    return (perp < radius) & (floor_pt ? along > 0 : along > -radius);
}

/* Directions lo..hi against point ``i``: every pair stored, kept if it passes, and each
 * slot's best raised. */
static inline Py_ssize_t walk(Py_ssize_t n, Py_ssize_t i, int32_t lo, int32_t hi, double x,
                              double y, int floor_pt, const double *d0, const double *d1,
                              double radius, Py_ssize_t base, int64_t *point, int64_t *slot,
                              double *value, double *best) {
    for (Py_ssize_t k = lo; k <= hi; k++) {
        double v;
        int ok = passes(x, y, d0[k], d1[k], floor_pt, radius, &v);
        point[n] = i;
        slot[n] = base + k;
        value[n] = v;
        n += ok;
        if (ok && v > best[base + k]) best[base + k] = v;
    }
    return n;
}

static PyObject *close_pairs(PyObject *self, PyObject *args) {
    Py_buffer floor_b, obst_b, d0_b, d1_b;
    double first, step, radius;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*y*y*ddd", &floor_b, &obst_b, &d0_b, &d1_b, &first, &step,
                          &radius))
        return NULL;
    PyObject *result = NULL, *near_bytes = NULL, *point_bytes = NULL, *slot_bytes = NULL;
    double *best = NULL;
    Py_ssize_t n_floor = floor_b.len / (Py_ssize_t)(2 * sizeof(double));
    Py_ssize_t n_obst = obst_b.len / (Py_ssize_t)(2 * sizeof(double));
    Py_ssize_t k_all = d0_b.len / (Py_ssize_t)sizeof(double);
    /* The grids proposer._pruned_extremes sends here; anything else raises (numpy's path). */
    if (floor_b.len % (2 * sizeof(double)) || obst_b.len % (2 * sizeof(double))
            || d0_b.len != d1_b.len || d0_b.len % sizeof(double) || !(step >= 1e-6)
            || !(step <= 2) || !(radius > 0) || !(radius < 1e100) || !(fabs(first) <= 100)
            || k_all < 1 || k_all > (1 << 20) || n_floor > (1 << 28) || n_obst > (1 << 28)
            || !aligned(&floor_b, 8) || !aligned(&obst_b, 8) || !aligned(&d0_b, 8)
            || !aligned(&d1_b, 8)) {
        PyErr_SetString(PyExc_ValueError, "close_pairs: bad point, direction or grid buffers");
        goto done;
    }
    const double *d0 = d0_b.buf, *d1 = d1_b.buf;
    Py_ssize_t n_all = n_floor + n_obst;
    best = malloc((size_t)k_all * 2 * sizeof(double));
    near_bytes = PyBytes_FromStringAndSize(NULL, n_all);
    if (!best || !near_bytes || reserve_points(n_all) < 0) {
        PyErr_NoMemory();
        goto done;
    }
    unsigned char *near = (unsigned char *)PyBytes_AS_STRING(near_bytes);
    double inv_step = 1.0 / step, period = 2 * M_PI / step;
    int32_t top = (int32_t)(k_all - 1);
    double near_r2 = (1.5 * radius) * (1.5 * radius) * 1.0001;
    double slope = ASIN_SLOPE * radius * inv_step, margin = MARGIN * inv_step;
    int32_t *lo = scratch.lo, *hi = scratch.hi;
    double *l = scratch.l, *h = scratch.h;
    unsigned char *wraps = scratch.wraps;
    Py_ssize_t total = 0;
    total += windows(floor_b.buf, n_floor, first, inv_step, slope, margin, near_r2, top,
                     period, l, h, lo, hi, near, wraps);
    total += windows(obst_b.buf, n_obst, first, inv_step, slope, margin, near_r2, top, period,
                     l + n_floor, h + n_floor, lo + n_floor, hi + n_floor, near + n_floor,
                     wraps + n_floor);
    if (reserve_pairs(total) < 0) {
        release_large_pairs();
        PyErr_NoMemory();
        goto done;
    }
    int64_t *point = scratch.point, *slot = scratch.slot;
    double *value = scratch.value;
    for (Py_ssize_t k = 0; k < k_all; k++) {
        best[k] = 0.0;
        best[k_all + k] = -INFINITY;
    }
    Py_ssize_t n = 0;
    for (Py_ssize_t i = 0; i < n_all; i++) {
        int floor_pt = i < n_floor;
        const double *at = floor_pt ? (const double *)floor_b.buf + 2 * i
                                    : (const double *)obst_b.buf + 2 * (i - n_floor);
        double x = at[0], y = at[1];
        Py_ssize_t base = floor_pt ? 0 : k_all;
        n = walk(n, i, lo[i], hi[i], x, y, floor_pt, d0, d1, radius, base, point, slot, value,
                 best);
        if (wraps[i])  /* the same bearing one period round either way (a wide fan) */
            for (int turn = -1; turn <= 1; turn += 2) {
                int32_t a, b;
                clip_window(l[i] + turn * period, h[i] + turn * period, top, &a, &b);
                n = walk(n, i, a, b, x, y, floor_pt, d0, d1, radius, base, point, slot, value,
                         best);
            }
    }
    for (Py_ssize_t s = 0; s < 2 * k_all; s++) best[s] -= CLOSE * (1.0 + fabs(best[s]));
    Py_ssize_t kept = 0;  /* the close pairs, in place, still in point order */
    for (Py_ssize_t j = 0; j < n; j++) {
        point[kept] = point[j];
        slot[kept] = slot[j];
        kept += value[j] >= best[slot[j]];
    }
    /* Bytes are not tracked by the garbage collector: nothing runs while they are made. */
    static const char none[1] = {0};
    point_bytes = PyBytes_FromStringAndSize(kept ? (const char *)point : none,
                                            kept * (Py_ssize_t)sizeof(int64_t));
    slot_bytes = PyBytes_FromStringAndSize(kept ? (const char *)slot : none,
                                           kept * (Py_ssize_t)sizeof(int64_t));
    release_large_pairs();
    if (point_bytes && slot_bytes) result = PyTuple_Pack(3, near_bytes, point_bytes, slot_bytes);
done:
    Py_XDECREF(near_bytes);
    Py_XDECREF(point_bytes);
    Py_XDECREF(slot_bytes);
    free(best);
    PyBuffer_Release(&floor_b);
    PyBuffer_Release(&obst_b);
    PyBuffer_Release(&d0_b);
    PyBuffer_Release(&d1_b);
    return result;
}

/* ground_points, before the rotation: the depth image's pixels on a ``stride`` grid that are
 * positive and finite (in pixel order), as the rows [u * z; v * z; z] of ``cam`` (3 * n
 * doubles, the rows one after another), with ``ru`` and ``rv`` the grid's ray factors. Each
 * value is numpy's: a float32 widened, then one multiply. Returns n. */
static PyObject *unproject(PyObject *self, PyObject *args) {
    Py_buffer depth_b, ru_b, rv_b, cam_b;
    Py_ssize_t height, width, stride;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*nnny*y*w*", &depth_b, &height, &width, &stride, &ru_b, &rv_b,
                          &cam_b))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t gh = stride > 0 && stride <= MAX_SIDE && height >= 0 && height <= MAX_SIDE
                    ? (height + stride - 1) / stride : 0;
    Py_ssize_t gw = stride > 0 && stride <= MAX_SIDE && width >= 0 && width <= MAX_SIDE
                    ? (width + stride - 1) / stride : 0;
    if (stride < 1 || stride > MAX_SIDE || height < 0 || height > MAX_SIDE || width < 0
            || width > MAX_SIDE || depth_b.len != height * width * 4 || ru_b.len != gh * gw * 8
            || rv_b.len != ru_b.len || cam_b.len < 3 * gh * gw * 8 || !aligned(&depth_b, 4)
            || !aligned(&ru_b, 8) || !aligned(&rv_b, 8) || !aligned(&cam_b, 8)) {
        PyErr_SetString(PyExc_ValueError, "unproject: bad depth, ray or output buffers");
        goto done;
    }
    const float *depth = depth_b.buf;
    const double *ru = ru_b.buf, *rv = rv_b.buf;
    double *cam = cam_b.buf;
    Py_ssize_t n = 0;
    for (Py_ssize_t v = 0; v < gh; v++) {
        const float *row = depth + v * stride * width;
        for (Py_ssize_t u = 0; u < gw; u++) {
            float z = row[u * stride];
            cam[2 * gh * gw + n] = (double)z;  /* z first, compacted below */
            n += (z > 0) & (z < INFINITY);
        }
    }
    /* The z row is at the end of the buffer; the rows move to [0, n), [n, 2n), [2n, 3n). */
    double *zs = cam + 2 * gh * gw;
    Py_ssize_t j = 0;
    for (Py_ssize_t v = 0; v < gh; v++) {
        const float *row = depth + v * stride * width;
        for (Py_ssize_t u = 0; u < gw; u++) {
            float z = row[u * stride];
            if ((z > 0) & (z < INFINITY)) {
                Py_ssize_t g = v * gw + u;
                double zd = zs[j];
                cam[j] = ru[g] * zd;
                cam[n + j] = rv[g] * zd;
                j++;
            }
        }
    }
    memmove(cam + 2 * n, zs, (size_t)n * sizeof(double));
    result = PyLong_FromSsize_t(n);
done:
    PyBuffer_Release(&depth_b);
    PyBuffer_Release(&ru_b);
    PyBuffer_Release(&rv_b);
    PyBuffer_Release(&cam_b);
    return result;
}

/* ground_points, after the rotation: ``rot`` (3 rows of n, world offsets from the camera)
 * split by height into floor and obstacle points, each in pixel order, as agent-frame
 * (x, y) rows of ``out``, the floor's first. Every value is numpy's own sequence of IEEE
 * operations. Returns (n_floor, n_kept). */
static PyObject *split_ground(PyObject *self, PyObject *args) {
    Py_buffer rot_b, out_b;
    double t0, t1, t2, px, py, pz, c, s, tol, top;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*ddddddddddw*", &rot_b, &t0, &t1, &t2, &px, &py, &pz, &c, &s,
                          &tol, &top, &out_b))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t n = rot_b.len / (Py_ssize_t)(3 * sizeof(double));
    if (rot_b.len != n * 3 * (Py_ssize_t)sizeof(double)
            || out_b.len < n * 2 * (Py_ssize_t)sizeof(double) || !aligned(&rot_b, 8)
            || !aligned(&out_b, 8)) {
        PyErr_SetString(PyExc_ValueError, "split_ground: bad rotation or output buffers");
        goto done;
    }
    const double *rx = rot_b.buf, *ry = rx + n, *rz = rx + 2 * n;
    double *out = out_b.buf;
    double neg_s = -s;
    Py_ssize_t kept = 0, n_floor = 0;
    for (int pass = 0; pass < 2; pass++) {  /* the floor's points, then the obstacles' */
        for (Py_ssize_t i = 0; i < n; i++) {
            double height = (rz[i] + t2) - pz;
            int take = pass == 0 ? fabs(height) < tol : (height >= tol) & (height <= top);
            if (!take) continue;
            double dx = (rx[i] + t0) - px, dy = (ry[i] + t1) - py;
            double a = dx * c, b = dy * s;
            out[2 * kept] = a + b;
            a = dx * neg_s;
            b = dy * c;
            out[2 * kept + 1] = a + b;
            kept++;
        }
        if (pass == 0) n_floor = kept;
    }
    result = Py_BuildValue("(nn)", n_floor, kept);
done:
    PyBuffer_Release(&rot_b);
    PyBuffer_Release(&out_b);
    return result;
}

static int compare_keys(const void *a, const void *b) {
    int64_t x = *(const int64_t *)a, y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

/* metrics.visible_keys of a uint16 millimetre depth image, before the rotation: the usable
 * pixels of the ``stride`` grid (``usable`` and ``metres`` are the 65 536-entry tables of
 * metrics._mm_tables) as rows [rx z; ry z; z] of ``pts`` (3 * n doubles, one row after
 * another). Returns n. */
static PyObject *mm_points(PyObject *self, PyObject *args) {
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
static PyObject *cell_keys(PyObject *self, PyObject *args) {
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

/* The offset of the first byte where two buffers of one length differ, or -1 (a drawn copy
 * of a frame against the frame: memcmp stops at the first change, where comparing whole
 * arrays reads both to the end). */
static PyObject *first_difference(PyObject *self, PyObject *args) {
    Py_buffer a_b, b_b;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*", &a_b, &b_b)) return NULL;
    PyObject *result = NULL;
    if (a_b.len != b_b.len) {
        PyErr_SetString(PyExc_ValueError, "first_difference: buffers of different lengths");
        goto done;
    }
    const unsigned char *a = a_b.buf, *b = b_b.buf;
    Py_ssize_t at = -1, lo = 0, block = 4096;
    while (lo < a_b.len) {  /* memcmp block by block, then the byte within the block */
        Py_ssize_t size = a_b.len - lo < block ? a_b.len - lo : block;
        if (memcmp(a + lo, b + lo, (size_t)size) != 0) {
            for (Py_ssize_t i = lo; i < lo + size; i++)
                if (a[i] != b[i]) {
                    at = i;
                    break;
                }
            break;
        }
        lo += size;
    }
    result = PyLong_FromSsize_t(at);
done:
    PyBuffer_Release(&a_b);
    PyBuffer_Release(&b_b);
    return result;
}

/* The largest of the bit patterns of a float32 image read as unsigned integers (the agent's
 * _clean_depth_max: for an image of finite, non-negative floats that is its largest value's
 * bits), in one vectorised pass. */
VECTOR_PASS
static uint32_t max_bits(const uint32_t *v, Py_ssize_t n) {
    uint32_t top = 0;
    for (Py_ssize_t i = 0; i < n; i++) top = v[i] > top ? v[i] : top;
    return top;
}

static PyObject *float_bits_max(PyObject *self, PyObject *args) {
    Py_buffer b;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*", &b)) return NULL;
    PyObject *result = NULL;
    if (b.len % 4 || b.len == 0 || !aligned(&b, 4)) {
        PyErr_SetString(PyExc_ValueError, "float_bits_max: not an aligned float32 buffer");
        goto done;
    }
    result = PyLong_FromUnsignedLong(max_bits(b.buf, b.len / 4));
done:
    PyBuffer_Release(&b);
    return result;
}

/* metrics.AoriPaper.update_keys's integer work for step t: ``keys`` (sorted, unique) against
 * the cells seen so far (``known`` sorted with their compact ``slot``s); ``bits`` holds a
 * bit per (cell, earlier step) in rows of ``width`` bytes, ``counts`` the steps that saw each
 * cell. Fills ``out_known``/``out_slot`` with the merged cells (a new cell's slot is the next
 * compact index, in key order), sets this step's bit and count of every cell it sees, and
 * returns (cells new this step, earlier steps sharing at least ``threshold`` of its cells,
 * cells whose count reached ``threshold``). Exact: integers throughout. */
static PyObject *aori_step(PyObject *self, PyObject *args) {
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

static uint32_t be32(const unsigned char *p) {
    return ((uint32_t)p[0] << 24) | ((uint32_t)p[1] << 16) | ((uint32_t)p[2] << 8) | p[3];
}

/* The PNG filters undone in place: ``raw`` holds height scanlines of a filter byte and
 * row_bytes bytes; the pixels go to ``out``. 0 on a filter type above 4. */
static int unfilter(const unsigned char *raw, Py_ssize_t height, Py_ssize_t row_bytes,
                    Py_ssize_t bpp, unsigned char *out) {
    for (Py_ssize_t y = 0; y < height; y++) {
        const unsigned char *src = raw + y * (row_bytes + 1) + 1;
        unsigned char *row = out + y * row_bytes;
        const unsigned char *up = y ? row - row_bytes : NULL;
        switch (src[-1]) {
        case 0:
            memcpy(row, src, (size_t)row_bytes);
            break;
        case 1:
            for (Py_ssize_t i = 0; i < row_bytes; i++)
                row[i] = (unsigned char)(src[i] + (i >= bpp ? row[i - bpp] : 0));
            break;
        case 2:
            if (up)
                for (Py_ssize_t i = 0; i < row_bytes; i++) row[i] = (unsigned char)(src[i] + up[i]);
            else
                memcpy(row, src, (size_t)row_bytes);
            break;
        case 3:
            for (Py_ssize_t i = 0; i < row_bytes; i++) {
                unsigned left = i >= bpp ? row[i - bpp] : 0, above = up ? up[i] : 0;
                row[i] = (unsigned char)(src[i] + ((left + above) >> 1));
            }
            break;
        case 4:
            for (Py_ssize_t i = 0; i < row_bytes; i++) {
                int left = i >= bpp ? row[i - bpp] : 0, above = up ? up[i] : 0;
                int corner = (i >= bpp && up) ? up[i - bpp] : 0;
                int p = left + above - corner;
                int pa = abs(p - left), pb = abs(p - above), pc = abs(p - corner);
                int pred = (pa <= pb && pa <= pc) ? left : (pb <= pc ? above : corner);
                row[i] = (unsigned char)(src[i] + pred);
            }
            break;
        default:
            return 0;
        }
    }
    return 1;
}

/* A chunk type libpng accepts: four ASCII letters. */
static int chunk_name(const unsigned char *k) {
    for (int i = 0; i < 4; i++)
        if (!((k[i] >= 'A' && k[i] <= 'Z') || (k[i] >= 'a' && k[i] <= 'z'))) return 0;
    return 1;
}

/* The ancillary chunks that change nothing OpenCV decodes (text, time, physical size,
 * colour and gamma notes it does not apply), and not past libpng's 8 MB limit for one;
 * any other chunk (eXIf, which OpenCV applies; iCCP; animation; private ones) leaves the
 * image to OpenCV. */
static int harmless(const unsigned char *k, uint32_t length) {
    static const char *const names[] = {"tEXt", "zTXt", "iTXt", "tIME", "pHYs", "gAMA",
                                        "cHRM", "sRGB", "sBIT", "bKGD"};
    if (length > 8000000u) return 0;
    for (size_t i = 0; i < sizeof names / sizeof names[0]; i++)
        if (memcmp(k, names[i], 4) == 0) return 1;
    return 0;
}

/* zlib's adler32 of ``p`` (its value for the same bytes), in 32-byte steps whose two sums
 * vectorise: over a step of bytes x_i, a grows by sum x_i and b by 32 a + sum (32 - i) x_i.
 * zlib's own loop, a byte at a time, cost more than the inflate it checks. */
VECTOR_PASS
static uint32_t adler32_of(const unsigned char *p, size_t n) {
    uint32_t a = 1, b = 0;
    while (n >= 32) {
        size_t steps = n / 32 < 128 ? n / 32 : 128; /* the sums stay far inside 64 bits */
        uint64_t sa = a, sb = b;
        for (size_t c = 0; c < steps; c++, p += 32) {
            uint32_t sum = 0, weighted = 0;
            for (int i = 0; i < 32; i++) {
                sum += p[i];
                weighted += (uint32_t)(32 - i) * p[i];
            }
            sb += 32 * sa + weighted;
            sa += sum;
        }
        a = (uint32_t)(sa % 65521);
        b = (uint32_t)(sb % 65521);
        n -= steps * 32;
    }
    for (; n; n--) {
        a = (a + *p++) % 65521;
        b = (b + a) % 65521;
    }
    return (b << 16) | a;
}

/* A zlib stream header of a 32 KB window (deflate, no preset dictionary, the check bits
 * right), which the raw inflate below (32 KB) resolves as zlib's inflate does. A header
 * declaring a smaller window is left to OpenCV: libpng holds the stream to it and refuses
 * distances beyond it ("invalid distance too far back"), where a 32 KB window would not. */
static int zlib_header_ok(const unsigned char *h) {
    return (h[0] & 0x0f) == 8 && (h[0] >> 4) == 7 && !(h[1] & 0x20)
           && ((unsigned)h[0] << 8 | h[1]) % 31 == 0;
}

/* Decode ``png``, an 8-bit RGB non-interlaced PNG of out's height and width, into ``out``
 * (height * width * 3 bytes), in one pass with the GIL released: every chunk whole with
 * its CRC right, IHDR first, the IDAT data one complete zlib stream of exactly the image's
 * size, IEND last; ancillary chunks skipped. 0 (for anything else, or damage) leaves the
 * decoding to the caller's general decoder, which decides. The pixels are the PNG's own
 * samples (inflate and the specification's filters: integers), as libpng gives them. */
static int decode_rgb_png(const unsigned char *png, Py_ssize_t len, Py_ssize_t height,
                          Py_ssize_t width, unsigned char *out) {
    static const unsigned char signature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
    if (len < 8 + 25 + 12 || memcmp(png, signature, 8) != 0) return 0;
    Py_ssize_t row_bytes = 3 * width, size = height * (row_bytes + 1);
    unsigned char *raw = malloc((size_t)size);
    if (!raw) return 0;
    z_stream z;
    memset(&z, 0, sizeof z);
    /* Raw deflate: the zlib header is checked here and the adler32 trailer against
     * adler32_of the output, as zlib's inflate checks them (the same streams pass). */
    if (inflateInit2(&z, -15) != Z_OK) {
        free(raw);
        return 0;
    }
    z.next_out = raw;
    z.avail_out = (uInt)size;
    int ok = 0, header = 0, stream_end = 0, in_idat = 0, after_idat = 0, zhead_n = 0, trail_n = 0;
    unsigned char zhead[2], trail[4];
    Py_ssize_t pos = 8;
    while (pos + 12 <= len) {
        uint32_t length = be32(png + pos);
        const unsigned char *kind = png + pos + 4, *body = png + pos + 8;
        if (length > (uint32_t)(len - pos - 12)) break;
        Py_ssize_t end = pos + 12 + (Py_ssize_t)length;
        if (!chunk_name(kind) || crc32(0L, kind, 4 + length) != be32(png + end - 4)) break;
        int is_idat = memcmp(kind, "IDAT", 4) == 0;
        if (in_idat && !is_idat) after_idat = 1;  /* the IDATs must come back to back */
        in_idat = is_idat;
        if (!header) {  /* IHDR first: the size asked for, 8-bit RGB, deflate, no interlace */
            static const unsigned char tail[5] = {8, 2, 0, 0, 0};
            if (memcmp(kind, "IHDR", 4) != 0 || length != 13 || be32(body) != (uint32_t)width
                    || be32(body + 4) != (uint32_t)height || memcmp(body + 8, tail, 5) != 0)
                break;
            header = 1;
        } else if (is_idat) {
            if (after_idat) break;  /* the general decoder decides */
            const unsigned char *in = body;
            uint32_t left = length;
            for (; left && zhead_n < 2; left--) zhead[zhead_n++] = *in++;
            if (zhead_n < 2) {
                pos = end;
                continue;
            }
            if (!zlib_header_ok(zhead)) break;
            if (!stream_end && left) {
                z.next_in = (Bytef *)in;
                z.avail_in = (uInt)left;
                while (z.avail_in) {
                    int r = inflate(&z, Z_NO_FLUSH);
                    if (r == Z_STREAM_END) {
                        stream_end = 1;
                        break;
                    }
                    if (r != Z_OK) goto finish;
                }
                in = z.next_in;
                left = z.avail_in;
            }
            /* after the stream, its 4-byte adler32 and nothing more */
            if (left > (uint32_t)(4 - trail_n)) break;
            memcpy(trail + trail_n, in, left);
            trail_n += (int)left;
        } else if (memcmp(kind, "IEND", 4) == 0) {
            ok = stream_end && trail_n == 4 && end == len && (Py_ssize_t)z.total_out == size
                 && adler32_of(raw, (size_t)size) == be32(trail);
            break;
        } else if (!harmless(kind, length)) {  /* a chunk that may change what OpenCV gives */
            break;
        }
        pos = end;
    }
finish:
    inflateEnd(&z);
    ok = ok && unfilter(raw, height, row_bytes, 3, out);
    free(raw);
    return ok;
}

static PyObject *png_rgb(PyObject *self, PyObject *args) {
    Py_buffer png_b, out_b;
    Py_ssize_t height, width;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*nnw*", &png_b, &height, &width, &out_b)) return NULL;
    PyObject *result = NULL;
    if (height < 1 || width < 1 || height > (1 << 16) || width > (1 << 16)
            || out_b.len != height * width * 3) {
        PyErr_SetString(PyExc_ValueError, "png_rgb: bad image size or output buffer");
        goto done;
    }
    int ok;
    Py_BEGIN_ALLOW_THREADS
    ok = decode_rgb_png(png_b.buf, png_b.len, height, width, out_b.buf);
    Py_END_ALLOW_THREADS
    result = PyBool_FromLong(ok);
done:
    PyBuffer_Release(&png_b);
    PyBuffer_Release(&out_b);
    return result;
}

static void put_be32(unsigned char *p, uint32_t v) {
    p[0] = (unsigned char)(v >> 24);
    p[1] = (unsigned char)(v >> 16);
    p[2] = (unsigned char)(v >> 8);
    p[3] = (unsigned char)v;
}

/* A chunk's length, type and CRC around the ``length`` body bytes already at p + 8. */
static unsigned char *seal_chunk(unsigned char *p, const char *kind, uint32_t length) {
    put_be32(p, length);
    memcpy(p + 4, kind, 4);
    put_be32(p + 8 + length, (uint32_t)crc32(0L, p + 4, 4 + length));
    return p + 12 + length;
}

#define PNG_HEAD (8 + 25 + 8) /* signature, IHDR, the IDAT's length and type */

/* ``rgb`` (height rows of width * 3 bytes) as an 8-bit RGB PNG into a malloc'd buffer:
 * every row with the Up filter (the first row's "above" is zeros: its bytes as they are),
 * the scanlines as one zlib stream at ``level`` in one IDAT, IEND. The stream is
 * ``zlib.compress`` of the same scanlines (deflateInit2 with window 15 and memLevel 8,
 * the whole input at once), so the numpy path gives the same bytes with the same zlib.
 * NULL when memory or deflate fail. */
static unsigned char *encode_rgb_png(const unsigned char *rgb, Py_ssize_t height,
                                     Py_ssize_t width, int level, Py_ssize_t *out_len) {
    size_t row_bytes = (size_t)width * 3, size = (size_t)height * (row_bytes + 1);
    unsigned char *lines = malloc(size);
    if (!lines) return NULL;
    for (Py_ssize_t y = 0; y < height; y++) {
        unsigned char *dst = lines + (size_t)y * (row_bytes + 1);
        const unsigned char *src = rgb + (size_t)y * row_bytes;
        dst[0] = 2;
        if (y == 0) {
            memcpy(dst + 1, src, row_bytes);
        } else {
            const unsigned char *above = src - row_bytes;
            for (size_t i = 0; i < row_bytes; i++) dst[1 + i] = (unsigned char)(src[i] - above[i]);
        }
    }
    z_stream z;
    memset(&z, 0, sizeof z);
    unsigned char *png = NULL;
    if (deflateInit2(&z, level, Z_DEFLATED, 15, 8, Z_DEFAULT_STRATEGY) != Z_OK) goto done;
    uLong bound = deflateBound(&z, (uLong)size);
    png = malloc(PNG_HEAD + (size_t)bound + 4 + 12);
    if (!png) goto end;
    z.next_in = lines;
    z.avail_in = (uInt)size;
    z.next_out = png + PNG_HEAD;
    z.avail_out = (uInt)bound;
    if (deflate(&z, Z_FINISH) != Z_STREAM_END) {
        free(png);
        png = NULL;
        goto end;
    }
    static const unsigned char signature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
    memcpy(png, signature, 8);
    unsigned char *ihdr = png + 8;
    put_be32(ihdr + 8, (uint32_t)width);
    put_be32(ihdr + 12, (uint32_t)height);
    memcpy(ihdr + 16, "\x08\x02\x00\x00\x00", 5); /* 8-bit RGB, deflate, filters, no interlace */
    unsigned char *idat = seal_chunk(ihdr, "IHDR", 13);
    unsigned char *iend = seal_chunk(idat, "IDAT", (uint32_t)z.total_out);
    *out_len = seal_chunk(iend, "IEND", 0) - png;
end:
    deflateEnd(&z);
done:
    free(lines);
    return png;
}

static PyObject *rgb_png(PyObject *self, PyObject *args) {
    Py_buffer rgb_b;
    Py_ssize_t height, width, len = 0;
    int level;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*nni", &rgb_b, &height, &width, &level)) return NULL;
    PyObject *result = NULL;
    /* the scanlines fit deflate's 32-bit counts and an IDAT's 31-bit length with room */
    if (height < 1 || width < 1 || height > (1 << 16) || width > (1 << 16)
            || height * (3 * width + 1) > (1 << 28) || rgb_b.len != height * width * 3
            || level < 1 || level > 9) {
        /* level 0's stored blocks follow the output buffer's size: not zlib.compress's */
        PyErr_SetString(PyExc_ValueError, "rgb_png: bad image size, buffer or level");
        goto done;
    }
    unsigned char *png;
    Py_BEGIN_ALLOW_THREADS
    png = encode_rgb_png(rgb_b.buf, height, width, level, &len);
    Py_END_ALLOW_THREADS
    if (!png) {
        PyErr_NoMemory();
        goto done;
    }
    result = PyBytes_FromStringAndSize((const char *)png, len);
    free(png);
done:
    PyBuffer_Release(&rgb_b);
    return result;
}

/* The ids in ``seg`` (int32) covering at least ``min_pixels`` pixels, 0 left out,
 * ascending, as int32 bytes; None when an id is outside 0..65535 (the caller's
 * np.unique decides). One pass, run by run (a frame is mostly long runs of one id), so
 * the range check and the count cost one step per run, not per pixel. */
static PyObject *seg_ids(PyObject *self, PyObject *args) {
    Py_buffer seg_b;
    Py_ssize_t min_pixels;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*n", &seg_b, &min_pixels)) return NULL;
    PyObject *result = NULL;
    if (seg_b.len % 4 || !aligned(&seg_b, 4)) {
        PyErr_SetString(PyExc_ValueError, "seg_ids: an aligned int32 buffer");
        goto done;
    }
    const int32_t *seg = seg_b.buf;
    Py_ssize_t n = seg_b.len / 4, found = 0;
    int32_t *ids = NULL;
    int in_range = 1, no_memory = 0;
    Py_BEGIN_ALLOW_THREADS
    /* calloc'd pages are zero until touched: only those up to the largest id are */
    uint64_t *counts = n ? calloc(65536, sizeof *counts) : NULL;
    ids = counts ? malloc(65536 * sizeof *ids) : NULL;
    no_memory = n && !ids;
    if (ids) {
        int32_t run_id = seg[0], top = 0;
        uint64_t run = 0;
        in_range = (uint32_t)run_id <= 65535;
        for (Py_ssize_t i = 0; i < n && in_range; i++) {
            if (seg[i] == run_id) {
                run++;
                continue;
            }
            counts[run_id] += run;
            top = run_id > top ? run_id : top;
            run_id = seg[i];
            run = 1;
            in_range = (uint32_t)run_id <= 65535;
        }
        if (in_range) {
            counts[run_id] += run;
            top = run_id > top ? run_id : top;
            uint64_t least = min_pixels > 1 ? (uint64_t)min_pixels : 1;
            for (int32_t id = 1; id <= top; id++)
                if (counts[id] >= least) ids[found++] = id;
        }
    }
    free(counts);
    Py_END_ALLOW_THREADS
    if (no_memory) {
        PyErr_NoMemory();
    } else if (!in_range) {
        result = Py_NewRef(Py_None);
    } else {
        result = PyBytes_FromStringAndSize((const char *)ids, found * (Py_ssize_t)sizeof *ids);
    }
    free(ids);
done:
    PyBuffer_Release(&seg_b);
    return result;
}

/* fixedmath's halving-tree sum (doraemon_replay/fixedmath.py), the same IEEE operations in the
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
static PyObject *tree_dot(PyObject *self, PyObject *args) {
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

/* m @ m.T of n float64 rows of k into out (n * n float64), each entry a tree_dot of two rows
 * (so exactly symmetric). */
static PyObject *tree_gram(PyObject *self, PyObject *args) {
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
    t = PyMem_Malloc((size_t)pow2_at_least(k > 0 ? k : 1) * sizeof(double));
    if (t == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    const double *m = m_b.buf;
    double *out = out_b.buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++) {
        for (Py_ssize_t j = i; j < n; j++) {
            const double *a = m + i * k, *b = m + j * k;
            for (Py_ssize_t x = 0; x < k; x++) t[x] = a[x] * b[x];
            out[i * n + j] = out[j * n + i] = tree_sum(t, k);
        }
    }
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    PyMem_Free(t);
    PyBuffer_Release(&m_b);
    PyBuffer_Release(&out_b);
    return result;
}

static PyMethodDef methods[] = {
    {"tree_dot", tree_dot, METH_VARARGS,
     "tree_dot(a, a_is_float32, b_float64) -> a . b as fixedmath.dot sums it."},
    {"tree_gram", tree_gram, METH_VARARGS,
     "tree_gram(m_float64, n, k, out) -> None: m @ m.T as fixedmath.gram makes it."},
    {"close_pairs", close_pairs, METH_VARARGS,
     "close_pairs(floor_xy, obstacles_xy, d0, d1, first, step, radius) -> (near, points, "
     "slots): float64 buffers in, bytes out (uint8 near flags; int64 pairs)."},
    {"unproject", unproject, METH_VARARGS,
     "unproject(depth, height, width, stride, ru, rv, cam) -> n: the valid grid pixels as "
     "rows [u z; v z; z] of cam."},
    {"split_ground", split_ground, METH_VARARGS,
     "split_ground(rot, t0, t1, t2, x, y, z, cos, sin, tol, top, out) -> (n_floor, n_kept)."},
    {"rgb_png", rgb_png, METH_VARARGS,
     "rgb_png(rgb, height, width, level) -> an 8-bit RGB PNG (Up filter, zlib at level 1..9)."},
    {"seg_ids", seg_ids, METH_VARARGS,
     "seg_ids(int32_segmentation, min_pixels) -> int32 ids as bytes, or None outside 0..65535."},
    {"png_rgb", png_rgb, METH_VARARGS,
     "png_rgb(png, height, width, out) -> False when the general decoder must decide."},
    {"aori_step", aori_step, METH_VARARGS,
     "aori_step(known, slot, bits, width, counts, keys, t, threshold, out_known, out_slot) "
     "-> (n_new, overlapping_steps, reached)."},
    {"float_bits_max", float_bits_max, METH_VARARGS,
     "float_bits_max(float32_buffer) -> the largest element's bits as an unsigned integer."},
    {"first_difference", first_difference, METH_VARARGS,
     "first_difference(a, b) -> the first byte offset where they differ, or -1."},
    {"mm_points", mm_points, METH_VARARGS,
     "mm_points(depth_mm, height, width, stride, rx, ry, metres, usable, pts) -> n."},
    {"cell_keys", cell_keys, METH_VARARGS,
     "cell_keys(xy, t0, t1, grid) -> sorted unique int64 cell keys as bytes, or None."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "_kernels",
    .m_doc = "The agent's and the metrics' hot loops, compiled.",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC PyInit__kernels(void) {
    PyObject *m = PyModule_Create(&module);
    if (m && PyModule_AddStringConstant(m, "ZLIB_VERSION", zlibVersion()) < 0) Py_CLEAR(m);
    return m;
}

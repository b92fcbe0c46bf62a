/* The proposer's hot loops (agent/proposer.py), compiled: the unprojection's passes before
 * and after the rotation (the rotation is fixedmath's product, in numpy), and the corridor
 * search of _pruned_extremes in one pass over the points instead of some forty numpy passes
 * over arrays of pairs.
 *
 * The corridor search: each point farther than 1.5 body radii gets a window of directions
 * around its bearing (wider than needed: a polynomial atan within 1e-5 rad, and asin(s)
 * bounded by 1.0946 s, inside a 2e-3 rad margin); each (point, direction) pair in it is
 * tested as numpy's dense formulas test it, and per direction the best ``along``
 * (``x * cos + y * sin``, as proposer._along) is kept; the pairs within CLOSE of that best
 * are returned, and numpy reads their values. Nearer points, and any point with a coordinate
 * that is not finite, come back as "near" for numpy's dense tests. Only the window search (a
 * superset either way) is built for AVX2 beside the baseline and assumes no FP traps. */
#include "../_kernels.h"

#define CLOSE 1e-12        /* relative: as proposer.CLOSE */
#define MARGIN 2e-3        /* rad: twice proposer.WINDOW_MARGIN, above the atan's error */
#define ASIN_SLOPE 1.0946  /* asin(s) <= 1.0946 s for 0 <= s <= 2/3 (asin(s) / s grows) */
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

PyObject *close_pairs(PyObject *self, PyObject *args) {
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
PyObject *unproject(PyObject *self, PyObject *args) {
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
PyObject *split_ground(PyObject *self, PyObject *args) {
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

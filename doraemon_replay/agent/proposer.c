/* The proposer's hot loops (agent/proposer.py), compiled: the unprojection, rotation and
 * height split of ground_points in one pass over the depth image, and the corridor search
 * of _pruned_extremes in one pass over the points instead of some forty numpy passes over
 * arrays of pairs.
 *
 * The corridor search: each point farther than 1.5 body radii gets a window of directions
 * around its bearing (wider than needed: a polynomial atan within 1e-5 rad, and asin(s)
 * bounded by 1.0946 s, inside a 2e-3 rad margin); each (point, direction) pair in it is
 * tested as numpy's dense formulas test it, and per direction the best ``along``
 * (``x * cos + y * sin``, as proposer._along: the same value bit for bit) is kept and
 * returned. Nearer points, and any point with a coordinate
 * that is not finite, come back as "near" for numpy's dense tests. Only the window search (a
 * superset either way) is built for AVX2 beside the baseline and assumes no FP traps. */
#include "../_kernels.h"

#define MARGIN 2e-3        /* rad: twice proposer.WINDOW_MARGIN, above the atan's error */
#define ASIN_SLOPE 1.0946  /* asin(s) <= 1.0946 s for 0 <= s <= 2/3 (asin(s) / s grows) */

/* Scratch buffers, kept between calls: a fresh malloc of a few hundred KB is an mmap, and
 * its page faults cost more than the search. A call holds the GIL throughout and runs no
 * Python code while it uses them (its results are copied out before any object that the
 * garbage collector tracks is made), so no other call can use them meanwhile. */
static struct {
    Py_ssize_t cap_points;
    int32_t *lo, *hi;
    double *l, *h;
    unsigned char *wraps;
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
 * (``wraps``) the same window one period round either way (clipped to the fan by the walk);
 * dense points get none and ``near`` set. ``l`` and ``h`` keep the unclipped window. */
static void windows(const double *xy, Py_ssize_t n, double first, double inv_step,
                    double slope, double margin, double near_r2, int32_t top, double period,
                    double *l, double *h, int32_t *lo, int32_t *hi, unsigned char *near,
                    unsigned char *wraps) {
    bearings(xy, n, first, inv_step, slope, margin, l, h);
    for (Py_ssize_t i = 0; i < n; i++) {
        double x = xy[2 * i], y = xy[2 * i + 1];
        int is_near = dense_point(x * x + y * y, near_r2);
        int32_t a, b;
        clip_window(l[i], h[i], top, &a, &b);
        int empty = is_near | (a > b);
        lo[i] = empty ? 1 : a;
        hi[i] = empty ? 0 : b;
        near[i] = (unsigned char)is_near;
        wraps[i] = (unsigned char)((!is_near) & ((l[i] < top - period + 1) | (h[i] > period - 1)));
    }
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

/* Directions lo..hi against one point: each slot's best raised by every pair that passes
 * (the first of equal values kept, as numpy's maximum keeps its first operand). */
static inline void walk(int32_t lo, int32_t hi, double x, double y, int floor_pt,
                        const double *d0, const double *d1, double radius, double *best) {
    for (Py_ssize_t k = lo; k <= hi; k++) {
        double v;
        int ok = passes(x, y, d0[k], d1[k], floor_pt, radius, &v);
        double b = best[k];
        best[k] = ok & (v > b) ? v : b;  /* a select, not a branch: it mispredicts */
    }
}

/* The corridor search of proposer._pruned_extremes: per direction, the largest ``along``
 * of a floor point and the largest ``-along`` of an obstacle point among the pairs that
 * pass the dense tests, over every point but the near ones (flagged in ``near`` for
 * numpy's dense tests). Each along is the elementwise product's own value (the same two
 * rounded products and sum as proposer._along), so the largest one is the very value
 * numpy's maximum over the close pairs reads. Returns (near, best): uint8 flags, and
 * 2 K float64 (the floor's K, 0.0 where none passed; the obstacles' K, -inf where none). */
PyObject *corridor_extremes(PyObject *self, PyObject *args) {
    Py_buffer floor_b, obst_b, d0_b, d1_b;
    double first, step, radius;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*y*y*ddd", &floor_b, &obst_b, &d0_b, &d1_b, &first, &step,
                          &radius))
        return NULL;
    PyObject *result = NULL, *near_bytes = NULL, *best_bytes = NULL;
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
        PyErr_SetString(PyExc_ValueError,
                        "corridor_extremes: bad point, direction or grid buffers");
        goto done;
    }
    const double *d0 = d0_b.buf, *d1 = d1_b.buf;
    Py_ssize_t n_all = n_floor + n_obst;
    /* Both results are made before the scratch buffers are used: no object is allocated
     * (so no collection, no finalizer calling here again) while they hold this call's data. */
    near_bytes = PyBytes_FromStringAndSize(NULL, n_all);
    best_bytes = PyBytes_FromStringAndSize(NULL, 2 * k_all * (Py_ssize_t)sizeof(double));
    if (!near_bytes || !best_bytes || reserve_points(n_all) < 0) {
        if (!PyErr_Occurred()) PyErr_NoMemory();
        goto done;
    }
    unsigned char *near = (unsigned char *)PyBytes_AS_STRING(near_bytes);
    double *best = (double *)PyBytes_AS_STRING(best_bytes);  /* bytes data: 8-aligned */
    double inv_step = 1.0 / step, period = 2 * M_PI / step;
    int32_t top = (int32_t)(k_all - 1);
    double near_r2 = (1.5 * radius) * (1.5 * radius) * 1.0001;
    double slope = ASIN_SLOPE * radius * inv_step, margin = MARGIN * inv_step;
    int32_t *lo = scratch.lo, *hi = scratch.hi;
    double *l = scratch.l, *h = scratch.h;
    unsigned char *wraps = scratch.wraps;
    windows(floor_b.buf, n_floor, first, inv_step, slope, margin, near_r2, top, period, l, h,
            lo, hi, near, wraps);
    windows(obst_b.buf, n_obst, first, inv_step, slope, margin, near_r2, top, period,
            l + n_floor, h + n_floor, lo + n_floor, hi + n_floor, near + n_floor,
            wraps + n_floor);
    for (Py_ssize_t k = 0; k < k_all; k++) {
        best[k] = 0.0;
        best[k_all + k] = -INFINITY;
    }
    for (Py_ssize_t i = 0; i < n_all; i++) {
        int floor_pt = i < n_floor;
        const double *at = floor_pt ? (const double *)floor_b.buf + 2 * i
                                    : (const double *)obst_b.buf + 2 * (i - n_floor);
        double x = at[0], y = at[1];
        double *slots = floor_pt ? best : best + k_all;
        walk(lo[i], hi[i], x, y, floor_pt, d0, d1, radius, slots);
        if (wraps[i])  /* the same bearing one period round either way (a wide fan) */
            for (int turn = -1; turn <= 1; turn += 2) {
                int32_t a, b;
                clip_window(l[i] + turn * period, h[i] + turn * period, top, &a, &b);
                walk(a, b, x, y, floor_pt, d0, d1, radius, slots);
            }
    }
    result = PyTuple_Pack(2, near_bytes, best_bytes);
done:
    Py_XDECREF(near_bytes);
    Py_XDECREF(best_bytes);
    PyBuffer_Release(&floor_b);
    PyBuffer_Release(&obst_b);
    PyBuffer_Release(&d0_b);
    PyBuffer_Release(&d1_b);
    return result;
}

/* ground_cloud's pass, without branches (the floor / obstacle split is data-dependent and
 * mispredicts): every pixel's values are computed and stored at both the floor's and the
 * obstacles' next row, and only the counts say which row it took. A pixel that is not
 * valid computes junk that no count keeps (hence no FP traps assumed). */
FLOOR_PASS
static void ground_pass(const float *depth, Py_ssize_t gh, Py_ssize_t gw, Py_ssize_t stride,
                        Py_ssize_t width, const double *ru, const double *rv, const double *r,
                        double t0, double t1, double t2, double px, double py, double pz,
                        double c, double s, double tol, double top, double *out, double *obst,
                        Py_ssize_t *n_valid_out, Py_ssize_t *n_floor_out, Py_ssize_t *n_obst_out) {
    double neg_s = -s;
    Py_ssize_t n_valid = 0, n_floor = 0, n_obst = 0;
    for (Py_ssize_t v = 0; v < gh; v++) {
        const float *row = depth + v * stride * width;
        const double *ru_v = ru + v * gw, *rv_v = rv + v * gw;
        for (Py_ssize_t u = 0; u < gw; u++) {
            float z = row[u * stride];
            int valid = (z > 0) & (z < INFINITY);
            double zd = (double)z, cx = ru_v[u] * zd, cy = rv_v[u] * zd;
            double rz = (cx * r[6] + cy * r[7]) + zd * r[8];
            double hgt = (rz + t2) - pz;
            int is_floor = valid & (fabs(hgt) < tol);
            int is_obst = valid & (hgt >= tol) & (hgt <= top);
            double rx = (cx * r[0] + cy * r[1]) + zd * r[2];
            double ry = (cx * r[3] + cy * r[4]) + zd * r[5];
            double dx = (rx + t0) - px, dy = (ry + t1) - py;
            double a = dx * c, b = dy * s;
            double lx = a + b;
            a = dx * neg_s;
            b = dy * c;
            double ly = a + b;
            out[2 * n_floor] = lx;
            out[2 * n_floor + 1] = ly;
            obst[2 * n_obst] = lx;
            obst[2 * n_obst + 1] = ly;
            n_valid += valid;
            n_floor += is_floor;
            n_obst += is_obst;
        }
    }
    *n_valid_out = n_valid;
    *n_floor_out = n_floor;
    *n_obst_out = n_obst;
}

/* ground_points in one pass over the depth image: each pixel of the ``stride`` grid that
 * is positive and finite (in pixel order) unprojected as [u z; v z; z] (``ru`` and ``rv``
 * the grid's ray factors, z the float32 widened), rotated by ``rot`` (3 x 3, row-major) as
 * fixedmath.matmul sums it (((a0 x + a1 y) + a2 z), each product rounded), and split by
 * height into floor and obstacle points, as agent-frame (x, y) rows of ``out`` (2 doubles a
 * grid pixel), the floor's first, each in pixel order. Every value is numpy's own sequence
 * of IEEE operations, with no arrays of points between the passes. Returns
 * (n_valid, n_floor, n_kept). */
PyObject *ground_cloud(PyObject *self, PyObject *args) {
    Py_buffer depth_b, ru_b, rv_b, rot_b, out_b;
    Py_ssize_t height, width, stride;
    double t0, t1, t2, px, py, pz, c, s, tol, top;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*nnny*y*y*ddddddddddw*", &depth_b, &height, &width, &stride,
                          &ru_b, &rv_b, &rot_b, &t0, &t1, &t2, &px, &py, &pz, &c, &s, &tol,
                          &top, &out_b))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t gh = stride > 0 && stride <= MAX_SIDE && height >= 0 && height <= MAX_SIDE
                    ? (height + stride - 1) / stride : 0;
    Py_ssize_t gw = stride > 0 && stride <= MAX_SIDE && width >= 0 && width <= MAX_SIDE
                    ? (width + stride - 1) / stride : 0;
    if (stride < 1 || stride > MAX_SIDE || height < 0 || height > MAX_SIDE || width < 0
            || width > MAX_SIDE || depth_b.len != height * width * 4 || ru_b.len != gh * gw * 8
            || rv_b.len != ru_b.len || rot_b.len != 9 * 8 || out_b.len < 2 * gh * gw * 8
            || !aligned(&depth_b, 4) || !aligned(&ru_b, 8) || !aligned(&rv_b, 8)
            || !aligned(&rot_b, 8) || !aligned(&out_b, 8)) {
        PyErr_SetString(PyExc_ValueError, "ground_cloud: bad depth, ray, rotation or output "
                        "buffers");
        goto done;
    }
    /* the obstacles' rows, until the floor's are known: scratch.l, 2 doubles a grid pixel */
    if (reserve_points(2 * gh * gw) < 0) {
        PyErr_NoMemory();
        goto done;
    }
    const float *depth = depth_b.buf;
    const double *ru = ru_b.buf, *rv = rv_b.buf, *r = rot_b.buf;
    double *out = out_b.buf, *obst = scratch.l;
    Py_ssize_t n_valid = 0, n_floor = 0, n_obst = 0;
    ground_pass(depth, gh, gw, stride, width, ru, rv, r, t0, t1, t2, px, py, pz, c, s, tol, top,
                out, obst, &n_valid, &n_floor, &n_obst);
    if (n_obst)  /* (obst may be NULL when the grid is empty) */
        memcpy(out + 2 * n_floor, obst, (size_t)n_obst * 2 * sizeof(double));
    result = Py_BuildValue("(nnn)", n_valid, n_floor, n_floor + n_obst);
done:
    PyBuffer_Release(&depth_b);
    PyBuffer_Release(&ru_b);
    PyBuffer_Release(&rv_b);
    PyBuffer_Release(&rot_b);
    PyBuffer_Release(&out_b);
    return result;
}

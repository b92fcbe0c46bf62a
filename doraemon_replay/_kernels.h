/* What the compiled kernels share: each domain's C file lies beside the Python module whose
 * numpy path it mirrors bit for bit (agent/proposer.c, agent/core.c, metrics.c, fixedmath.c,
 * log/writer.c, vlm/keys.c), and _kernels.c puts their functions in one extension module,
 * doraemon_replay._kernels (one import, one switch in compiled.py).
 *
 * Every value that decides or is returned is computed with the numpy expression's own IEEE
 * operations in the same order: the build turns FMA contraction off, so ``x * a - y * b``
 * rounds twice, as numpy's two ufuncs do.
 *
 * No numpy headers: arrays come in through the buffer protocol, results go out as bytes or
 * into buffers the caller made. */
#ifndef DORAEMON_KERNELS_H
#define DORAEMON_KERNELS_H
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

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

#define MAX_SIDE (1 << 24) /* image sides and strides the kernels take (sizes cannot overflow) */

/* Whether every buffer is aligned for its element type (numpy's views need not be). */
static inline int aligned(const Py_buffer *b, size_t size) {
    return ((uintptr_t)b->buf % size) == 0;
}

/* agent/proposer.c */
PyObject *corridor_extremes(PyObject *self, PyObject *args);
PyObject *ground_cloud(PyObject *self, PyObject *args);
/* agent/core.c */
PyObject *float_bits_max(PyObject *self, PyObject *args);
/* metrics.c */
PyObject *mm_points(PyObject *self, PyObject *args);
PyObject *cell_keys(PyObject *self, PyObject *args);
PyObject *aori_step(PyObject *self, PyObject *args);
/* log/writer.c */
PyObject *seg_ids(PyObject *self, PyObject *args);
/* vlm/keys.c */
PyObject *first_difference(PyObject *self, PyObject *args);
/* fixedmath.c */
PyObject *tree_dot(PyObject *self, PyObject *args);
PyObject *tree_gram(PyObject *self, PyObject *args);
PyObject *small_matmul(PyObject *self, PyObject *args);

#endif

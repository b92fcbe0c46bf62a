/* The recorder's segmentation pass (log/writer.py: visible_ids). */
#include "../_kernels.h"

/* The ids in ``seg`` (int32) covering at least ``min_pixels`` pixels, 0 left out,
 * ascending, as int32 bytes; None when an id is outside 0..65535 (the caller's
 * np.unique decides). One pass, run by run (a frame is mostly long runs of one id), so
 * the range check and the count cost one step per run, not per pixel. */
PyObject *seg_ids(PyObject *self, PyObject *args) {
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

/* The VLM key's image hash (vlm/keys.py): where two frames first differ. */
#include "../_kernels.h"

/* The offset of the first byte where two buffers of one length differ, or -1 (a drawn copy
 * of a frame against the frame: memcmp stops at the first change, where comparing whole
 * arrays reads both to the end). */
PyObject *first_difference(PyObject *self, PyObject *args) {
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

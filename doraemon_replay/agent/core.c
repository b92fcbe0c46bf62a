/* The agent's depth check (agent/core.py): the largest float32 bit pattern of a frame. */
#include "../_kernels.h"

/* The largest of the bit patterns of a float32 image read as unsigned integers (the agent's
 * _clean_depth_max: for an image of finite, non-negative floats that is its largest value's
 * bits), in one vectorised pass. */
VECTOR_PASS
static uint32_t max_bits(const uint32_t *v, Py_ssize_t n) {
    uint32_t top = 0;
    for (Py_ssize_t i = 0; i < n; i++) top = v[i] > top ? v[i] : top;
    return top;
}

PyObject *float_bits_max(PyObject *self, PyObject *args) {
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

/* The extension module doraemon_replay._kernels: the functions of each domain's C file
 * (see _kernels.h), in one table. */
#include "_kernels.h"

static PyMethodDef methods[] = {
    {"tree_dot", tree_dot, METH_VARARGS,
     "tree_dot(a, a_is_float32, b_float64) -> a . b as fixedmath.dot sums it."},
    {"small_matmul", small_matmul, METH_VARARGS,
     "small_matmul(a, b, m, k, n, out) -> None: a @ b as fixedmath.matmul sums it."},
    {"tree_gram", tree_gram, METH_VARARGS,
     "tree_gram(m_float64, n, k, out) -> None: m @ m.T as fixedmath.gram makes it."},
    {"corridor_extremes", corridor_extremes, METH_VARARGS,
     "corridor_extremes(floor_xy, obstacles_xy, d0, d1, first, step, radius) -> (near, best): "
     "float64 buffers in, bytes out (uint8 near flags; 2 K float64 extremes)."},
    {"ground_cloud", ground_cloud, METH_VARARGS,
     "ground_cloud(depth, height, width, stride, ru, rv, rot, t0, t1, t2, x, y, z, cos, sin, "
     "tol, top, out) -> (n_valid, n_floor, n_kept): the agent-frame floor and obstacle rows."},
    {"seg_ids", seg_ids, METH_VARARGS,
     "seg_ids(int32_segmentation, min_pixels) -> int32 ids as bytes, or None outside 0..65535."},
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
    return PyModule_Create(&module);
}

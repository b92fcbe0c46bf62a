"""Numbers that decide or are logged: fixed-order arithmetic (no BLAS), quantization,
the metric math, and the loader of the compiled kernels that mirror them bit for bit."""

"""The one compiled part: the agent's and the metrics' hot loops (doraemon_replay/_kernels.c).

Everything else is in pyproject.toml. The extension is optional: where it cannot be built
(no C compiler), the install goes on and numpy's paths run instead, with the same results
bit for bit (tests/test_proposer_kernels.py and tests/test_fast_kernels.py run both ways).
"""

import sys

from setuptools import Extension, setup

# No FMA contraction: each ``x * a - y * b`` must round twice, as numpy's two ufuncs do.
FLAGS = ([] if sys.platform == "win32"
         else ["-O3", "-ffp-contract=off", "-fno-fast-math", "-fno-math-errno"])

# zlib inflates an RGB frame's PNG there (its header ships with any Python build's zlib).
setup(ext_modules=[Extension("doraemon_replay._kernels", ["doraemon_replay/_kernels.c"],
                             libraries=["z"], extra_compile_args=FLAGS, optional=True)])

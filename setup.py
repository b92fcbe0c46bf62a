"""The one compiled part: the agent's and the metrics' hot loops, one C file per domain beside
the module whose numpy path it mirrors (see doraemon_replay/_kernels.h), in one extension.

Everything else is in pyproject.toml. The extension is optional: where it cannot be built
(no C compiler), the install goes on and numpy's paths run instead, with the same results
bit for bit (tests/test_proposer_kernels.py, tests/test_fast_kernels.py and
tests/test_fixedmath.py run both ways). ``DORAEMON_SANITIZE=1`` builds it with ASan and UBSan
(``make test-sanitize``).
"""

import os
import sys

from setuptools import Extension, setup

SOURCES = ["doraemon_replay/_kernels.c", "doraemon_replay/agent/proposer.c",
           "doraemon_replay/agent/core.c", "doraemon_replay/numeric/metrics.c",
           "doraemon_replay/numeric/fixedmath.c", "doraemon_replay/log/writer.c",
           "doraemon_replay/vlm/keys.c"]

# No FMA contraction: each ``x * a - y * b`` must round twice, as numpy's two ufuncs do.
FLAGS = ([] if sys.platform == "win32"
         else ["-O3", "-ffp-contract=off", "-fno-fast-math", "-fno-math-errno"])
LINK: list[str] = []
if os.environ.get("DORAEMON_SANITIZE") == "1":
    # Every UB check traps (no "recover and go on"); -O1 keeps the stacks readable.
    SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=undefined",
                "-fno-omit-frame-pointer", "-g"]
    FLAGS = [f for f in FLAGS if f != "-O3"] + ["-O1", *SANITIZE]
    LINK = SANITIZE

setup(ext_modules=[Extension("doraemon_replay._kernels", SOURCES, depends=["doraemon_replay/_kernels.h"],
                             extra_compile_args=FLAGS, extra_link_args=LINK,
                             optional=os.environ.get("DORAEMON_SANITIZE") != "1")])

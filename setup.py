"""The optional native kernels (flatport/_native.cpp); everything else is in pyproject.toml.

The extension is optional: where no C++ compiler is found or the build fails, the install goes on without it
and flatport runs its JAX kernels (`flatport._native.AVAILABLE` says which).
"""

import os
import sys

from setuptools import Extension, setup

if sys.platform == "win32":
    args = ["/O2", "/fp:precise"]
else:
    # No fast-math and no FMA contraction: the operations of the JAX reference kernels as written (XLA:CPU
    # itself contracts some into FMAs: the paths agree to a few ulps, tests/test_native.py).
    # -fno-math-errno and -fno-trapping-math let sqrt and the selects vectorise (they change no result:
    # errno and floating-point exception flags only).
    args = [
        "-O3",
        "-std=c++17",
        "-fno-math-errno",
        "-fno-trapping-math",
        "-ffp-contract=off",
        "-fopenmp-simd",
    ]

native = Extension(
    "flatport._native_kernels", ["flatport/_native.cpp"], extra_compile_args=args, optional=True
)
setup(ext_modules=[] if os.environ.get("FLATPORT_NO_NATIVE_BUILD") else [native])

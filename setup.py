"""Build hook for the optional C scanner that speeds up BVH reading.

Everything else is declared in pyproject.toml. The extension is optional: when no C compiler is
available the pure-numpy scanner in mocap.converters.bvh is used instead.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "mocap.converters._bvhscan",
            sources=["converters/_bvhscan.c"],
            optional=True,
            extra_compile_args=["-O3", "-fno-math-errno"],
        )
    ]
)

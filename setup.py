"""The one part of the build pyproject.toml cannot declare: the engine's optional compiled loops.

`pvfh_swarm.world._kernel` (world/_kernel.c) runs the engine step's element-wise arithmetic in C,
the same IEEE operations in the same order as the numpy code it stands in for, so the same bits:
hence floating-point contraction (fused multiply-add) off and no fast-math. It is optional: where
no C compiler is at hand the build goes on without it and the world runs the numpy code
(world/kernel.py; docs/PERFORMANCE.md, "The engine step").
"""

from setuptools import Extension, setup

KERNEL = Extension(
    "pvfh_swarm.world._kernel",
    sources=["world/_kernel.c"],
    extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math", "-std=c11"],
    optional=True,
)

setup(ext_modules=[KERNEL])

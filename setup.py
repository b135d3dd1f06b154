"""Build of posecli's one compiled module, the fixed-order kernels of the forward pass.

The module is optional: where it cannot be built, posecli runs the same arithmetic in NumPy
(posecli/kernels/ordered.py), giving the same bytes, only slower. Its flags forbid what would
change the bits from one machine to another: fused multiply-adds and reassociation.
"""

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

FLAGS = {
    "msvc": ["/O2", "/fp:precise"],
    "unix": ["-O3", "-ffp-contract=off", "-fno-fast-math", "-fno-finite-math-only"],
}


class BuildOrdered(build_ext):
    def build_extensions(self) -> None:
        kind = self.compiler.compiler_type
        for ext in self.extensions:
            ext.extra_compile_args = list(FLAGS.get(kind, FLAGS["unix"]))
            if kind != "msvc":
                ext.libraries = ["m"]
        super().build_extensions()


setup(
    ext_modules=[Extension("posecli.kernels._ordered", ["posecli/kernels/_ordered.c"],
                           depends=["posecli/kernels/_fit.h", "posecli/kernels/_ordered_kernels.h",
                                    "posecli/kernels/_ordered_skeleton.h",
                                    "posecli/kernels/_ordered_skinning.h"], optional=True)],
    cmdclass={"build_ext": BuildOrdered},
)

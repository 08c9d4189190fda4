"""Build step of dualarm: the distance kernels and the policy loop compiled ahead of time.

Everything else is in pyproject.toml. ``build_ext`` compiles ``dualarm._kernels_aot`` with
numba.pycc (``dualarm._aot.build``), so that the first ``dualarm distance``, batch, monitor
tick or replay after an install neither compiles nor imports numba. It is compiled for
this machine's CPU (``DUALARM_AOT_CPU=generic`` in the environment: the architecture's
generic CPU, for a build that runs elsewhere). If that fails (no C compiler, no numba.pycc), the
install goes on with a one-line warning and dualarm uses numba's JIT kernel, which gives
the same bits. Editable install, after editing a kernel: ``python setup.py build_ext
--inplace``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

SRC = Path(__file__).resolve().parent / "src"


class BuildKernels(build_ext):
    """build_ext for the one numba.pycc module: no C sources of ours; never fails."""

    def build_extension(self, ext: Extension) -> None:
        target = Path(self.get_ext_fullpath(ext.name))
        try:
            sys.path.insert(0, str(SRC))
            from dualarm import _aot

            if Path(_aot.__file__).resolve().parent != SRC / "dualarm":
                raise RuntimeError(f"imported dualarm from {_aot.__file__}, not from {SRC}")
            _aot.build(target.parent, target.name,
                       cpu=os.environ.get("DUALARM_AOT_CPU", "host").strip() or "host")
        except Exception as exc:  # any failure: JIT instead, said in one line
            msg = " ".join(f"{type(exc).__name__}: {exc}".split())[:300]
            print(f"WARNING: dualarm: the ahead-of-time kernel was not built ({msg}); "
                  "dualarm will use numba's JIT kernel (same results, slower first call)",
                  file=sys.stderr)
        finally:
            if sys.path and sys.path[0] == str(SRC):
                del sys.path[0]


setup(
    ext_modules=[Extension("dualarm._kernels_aot", sources=[])],
    cmdclass={"build_ext": BuildKernels},
)

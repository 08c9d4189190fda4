"""The single-configuration kernel compiled ahead of time, and the choice between it and JIT.

``dualarm.distance._kernels`` is compiled by numba just in time; its first call in a process costs
about 0.8 s even when numba's on-disk cache holds the machine code (importing numba and
its target context) and several seconds when the cache is empty (first run after an
install). So the functions of one configuration, :func:`dualarm.distance._kernels.evaluate_one`
(``DualArmSystem.min_distance`` of one configuration, the monitor's tick) and
:func:`dualarm.distance._kernels.key_points_serial` (``DualArmSystem.key_points``), are also
compiled at install time by ``numba.pycc`` into the extension module
``dualarm.distance._kernels_aot`` (``setup.py``, build step ``build_ext``), which needs
neither numba nor a compiler at run time.

The module carries :func:`source_hash` of the files it was compiled from (:data:`SOURCES`).
It is used only when that hash equals the hash of the files installed now, so a module
built from other sources is never used: the JIT kernel is. :func:`kernels` makes the
choice once per process; ``DUALARM_KERNEL=jit`` in the environment forces JIT;
``dualarm.kernel_info()`` and ``dualarm config --show`` say which runs and why. Batches
(``evaluate_serial``, ``evaluate_parallel``) and every other kernel are always JIT.

Rebuild after editing a file of :data:`SOURCES` in an editable install:
``python setup.py build_ext --inplace`` (or ``pip install -e .`` again).
"""

from __future__ import annotations

import hashlib
import importlib
import os
from pathlib import Path
from types import ModuleType

#: Full name of the extension module built at install.
MODULE = "dualarm.distance._kernels_aot"
#: Files of the package the module is compiled from, in hash order: the kernels, the
#: constants they bake in, and this file (which holds the exported signatures).
#: Paths are relative to the package ``dualarm``.
SOURCES = ("distance/_kernels.py", "distance/_layout.py", "distance/_gjk.py",
           "distance/segment.py",
           "_tolerances.py", "distance/_aot.py")
#: Exported functions of dualarm.distance._kernels and their numba signatures. Joint vectors may
#: have any strides (the monitor passes views); config, buffers and outputs are contiguous.
EXPORTS = {
    "evaluate_one": "Tuple((f8, f8, i8, i8, i8, i8))(f8[:], f8[:], f8[::1], f8[::1])",
    "key_points_serial": "i8(f8[:, ::1], f8[::1], i8, f8[:, :, ::1])",
}
#: Environment variable: "jit" forces the JIT kernel; unset, empty or "auto" chooses.
ENV = "DUALARM_KERNEL"

_PACKAGE_DIR = Path(__file__).resolve().parents[1]
_choice: tuple[ModuleType | None, str, str] | None = None
_impl: ModuleType | None = None


def source_hash(package_dir: str | os.PathLike | None = None) -> int:
    """63-bit hash (int >= 0) of the contents of :data:`SOURCES` in ``package_dir``
    (default: the directory of the package ``dualarm``)."""
    root = Path(package_dir) if package_dir is not None else _PACKAGE_DIR
    h = hashlib.sha256()
    for name in SOURCES:
        data = (root / name).read_bytes()
        h.update(f"{name}\0{len(data)}\0".encode())
        h.update(data)
    return int.from_bytes(h.digest()[:8], "little") & ((1 << 63) - 1)


def build(output_dir: str | os.PathLike, output_file: str | None = None) -> Path:
    """Compile :data:`EXPORTS` and :func:`source_hash` into an extension module in
    ``output_dir`` (file name ``output_file``, default the platform's name for
    ``_kernels_aot``). Imports numba.pycc and needs a C compiler; raises on failure.
    Returns the path of the module."""
    from numba.pycc import CC

    from dualarm.distance import _kernels

    digest = source_hash()

    def kernel_source_hash():
        return digest

    cc = CC(MODULE.rsplit(".", 1)[1], source_module=_kernels)
    cc.output_dir = os.fspath(output_dir)
    if output_file is not None:
        cc.output_file = output_file
    for name, sig in EXPORTS.items():
        cc.export(name, sig)(getattr(_kernels, name).py_func)
    cc.export("source_hash", "i8()")(kernel_source_hash)
    Path(output_dir).mkdir(parents=True, exist_ok=True)
    cc.compile()
    return Path(output_dir) / cc.output_file


def _choose() -> tuple[ModuleType | None, str, str]:
    """(the AOT module or None for JIT, "aot" or "jit", why)."""
    mode = os.environ.get(ENV, "").strip().lower()
    if mode == "jit":
        why = f"JIT (numba): forced by {ENV}=jit"
    elif mode not in ("", "auto"):  # not understood: the kernel that is always there
        why = f"JIT (numba): {ENV}={mode!r} is neither 'jit' nor 'auto'"
    else:
        try:
            mod = importlib.import_module(MODULE)
            built = int(mod.source_hash())
        except ImportError as exc:
            why = (f"JIT (numba): the ahead-of-time module is not built ({exc}); "
                   "reinstall with a C compiler to build it")
        except Exception as exc:  # built for another NumPy, another layout: never use it
            why = f"JIT (numba): the ahead-of-time module cannot be used ({exc})"
        else:
            if built == source_hash():
                return mod, "aot", f"ahead-of-time ({Path(mod.__file__).name})"
            why = ("JIT (numba): the ahead-of-time module was built from other sources "
                   "than the installed ones; rebuild it with `python setup.py build_ext "
                   "--inplace` (editable install) or reinstall")
    return None, "jit", why


def _chosen() -> tuple[ModuleType | None, str, str]:
    global _choice
    if _choice is None:
        _choice = _choose()
    return _choice


def kernels() -> ModuleType:
    """The module whose ``evaluate_one`` and ``key_points_serial`` this process uses:
    ``dualarm.distance._kernels_aot`` when it matches the installed sources, else
    ``dualarm.distance._kernels`` (which imports numba). Chosen once per process."""
    global _impl
    if _impl is None:
        mod = _chosen()[0]
        if mod is None:
            from dualarm.distance import _kernels as mod
        _impl = mod
    return _impl


def kernel_info() -> dict[str, str]:
    """Which kernel computes what in this process, and why.

    Returns
    -------
    dict
        ``"single"``: "aot" or "jit", the kernel of one configuration
        (``DualArmSystem.min_distance`` of one configuration with the exact method,
        ``key_points``, the monitor's tick); ``"batch"``: always "jit" (numba);
        ``"detail"``: one sentence saying why (e.g. the ahead-of-time module is missing
        or was built from other sources; ``DUALARM_KERNEL=jit`` forces JIT).

    Examples
    --------
    >>> import dualarm
    >>> dualarm.kernel_info()["batch"]
    'jit'
    """
    _, kind, why = _chosen()
    return {"single": kind, "batch": "jit", "detail": why}

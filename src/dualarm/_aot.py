"""The kernels compiled ahead of time, and the choice between them and numba's JIT.

The distance kernels (:mod:`dualarm.distance._kernels`), the policy loop
(:mod:`dualarm.monitor._kernels`) and the CSV formatter (:mod:`dualarm.logs._format`) are
compiled by numba just in time; their first call in a process costs about 0.6 s even when
numba's on-disk cache holds the machine code (importing numba and its target context) and
several seconds when the cache is empty (first run after an install). So the calls that
the commands make are also compiled at install time by ``numba.pycc`` into one extension
module, ``dualarm._kernels_aot`` (``setup.py``, build step ``build_ext``), which needs
neither numba nor a compiler at run time (:data:`EXPORTS`):

- distance: ``evaluate_one`` (one configuration: ``DualArmSystem.min_distance``,
  ``distance_query``, the monitor's tick), ``key_points_serial``
  (``DualArmSystem.key_points``) and the unit of work of a batch, ``evaluate_range`` (rows
  k_start .. k_stop - 1), compiled to release the GIL: :func:`run_batch` splits a large
  batch over threads of its own (:func:`batch_threads`), as numba's ``evaluate_parallel``
  does over numba's; ``hull_distance_grid`` (GJK over a grid of poses: the proof of the
  shoulder pairs a per-link system leaves out, :mod:`dualarm.distance.shoulders`);
- the policy: ``policy_step`` (one tick), ``policy_run`` (a recording) and ``time_check``
  (a recording's time faults);
- the CSV logs' number formatter, ``format_rows`` (:mod:`dualarm.logs._format`).

The module carries :func:`source_hash` of the files it was compiled from (:data:`SOURCES`).
It is used only when that hash equals the hash of the files installed now, so a module
built from other sources is never used: the JIT kernels are. It is compiled for the CPU it
is built on (``cpu="host"``, as numba's JIT compiles: the batch's loops then use its vector
width; ``DUALARM_AOT_CPU=generic`` at build time gives the architecture's generic CPU), and
then carries :func:`cpu_fingerprint` of that CPU: a module built on another CPU is not used
either. The choice is made once per process (:func:`kernels`, :func:`policy_kernels`,
:func:`log_kernels`);
``DUALARM_KERNEL=jit`` in the environment forces JIT; ``dualarm.kernel_info()`` and
``dualarm config --show`` say which runs and why. Every other kernel (the sampled method of
a batch runs through the same ``evaluate_range``) is JIT.

Rebuild after editing a file of :data:`SOURCES` in an editable install:
``python setup.py build_ext --inplace`` (or ``pip install -e .`` again).
"""

from __future__ import annotations

import hashlib
import importlib
import itertools
import os
import threading
from pathlib import Path
from types import ModuleType

#: Full name of the extension module built at install.
MODULE = "dualarm._kernels_aot"
#: Files of the package the module is compiled from, in hash order: the kernels, the
#: constants and records they bake in, and this file (which holds the exported signatures).
#: Paths are relative to the package ``dualarm``.
SOURCES = ("distance/_kernels.py", "distance/_layout.py", "distance/_gjk.py",
           "distance/segment.py", "_tolerances.py", "monitor/_kernels.py",
           "monitor/_layout.py", "names.py", "logs/_format.py", "_aot.py")
_DISTANCE = "dualarm.distance._kernels"
_POLICY = "dualarm.monitor._kernels"
_FORMAT = "dualarm.logs._format"
#: Exported functions: name -> (the module that defines it, its numba signature). Joint
#: vectors may have any strides (the monitor passes views); config, buffers, records (as
#: bytes) and outputs are contiguous.
EXPORTS = {
    "evaluate_one": (_DISTANCE,
                     "Tuple((f8, f8, i8, i8, i8, i8))(f8[:], f8[:], f8[::1], f8[::1])"),
    "key_points_serial": (_DISTANCE, "i8(f8[:, ::1], f8[::1], i8, f8[:, :, ::1])"),
    "hull_distance_grid": (_DISTANCE, "void(f8[::1], f8[::1], f8[::1], f8[::1], f8[:, ::1])"),
    "segment_pair": (_DISTANCE, "UniTuple(f8, 3)(f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, "
                                "f8)"),
    "evaluate_range": (_DISTANCE, "void(f8[:, ::1], f8[:, ::1], i8, i8, f8[::1], f8[:, ::1], "
                                  "i8[::1], f8[:, ::1], i8[:, ::1], f8[:, :, :, ::1])"),
    "policy_step": (_POLICY, "Tuple((i8, f8, f8, f8, f8, f8, i8, b1))(u1[::1], u1[::1], "
                             "f8[::1], i8[::1], f8, f8, i8, f8, i8, f8, f8, f8)"),
    "policy_run": (_POLICY, "void(u1[::1], u1[::1], f8[::1], f8[::1], i8[::1], f8[::1], "
                            "i8[::1], f8[:, ::1], i8[::1], f8[::1], f8[:, ::1], f8[::1], "
                            "i8[::1], b1[::1])"),
    "time_check": (_POLICY, "f8(f8[::1], f8, b1[::1], f8[::1])"),
    "format_rows": (_FORMAT, "i8(f8[:, ::1], i8[::1], i8[::1], i8[::1], i8[::1], i8[:, ::1], "
                             "u1[::1], i8[:, ::1], i8[::1], u1[::1])"),
}
#: Exports compiled to release the GIL while they run (several threads call them at once).
NOGIL = ("evaluate_range", "format_rows", "key_points_serial", "policy_run")
#: Rows a thread takes at a time in :func:`run_batch` (threads take chunks until none is
#: left, so a thread slowed by another process does less of the batch): 10 kernel blocks.
CHUNK = 1920
#: Environment variable: "jit" forces the JIT kernel; unset, empty or "auto" chooses.
ENV = "DUALARM_KERNEL"

_PACKAGE_DIR = Path(__file__).resolve().parent
_choice: tuple[ModuleType | None, str, str] | None = None
_impl: dict[str, ModuleType] = {}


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


def cpu_fingerprint() -> int:
    """63-bit hash (int > 0) of this CPU's model name and feature flags (the first processor
    of /proc/cpuinfo), or 0 where they cannot be read."""
    fields = []
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if not line.strip():
                    break
                key = line.split(":", 1)[0].strip()
                if key in ("vendor_id", "model name", "flags"):
                    fields.append(line.strip())
    except OSError:
        return 0
    if not fields:
        return 0
    h = hashlib.sha256("\n".join(fields).encode()).digest()
    return (int.from_bytes(h[:8], "little") & ((1 << 63) - 1)) or 1


def build(output_dir: str | os.PathLike, output_file: str | None = None, *,
          cpu: str = "") -> Path:
    """Compile :data:`EXPORTS` and :func:`source_hash` into an extension module in
    ``output_dir`` (file name ``output_file``, default the platform's name for
    ``_kernels_aot``), for the LLVM CPU name ``cpu`` ("" or "generic" the architecture's
    generic CPU, "host" this machine's when :func:`cpu_fingerprint` can tell it, else
    generic). Imports numba.pycc and needs a C compiler; raises on failure. Returns the path
    of the module."""
    from numba.pycc import CC

    sources = {mod: importlib.import_module(mod) for mod, _ in EXPORTS.values()}

    digest = source_hash()

    def kernel_source_hash():
        return digest

    cpu = "" if cpu == "generic" else cpu
    fingerprint = cpu_fingerprint() if cpu == "host" else 0
    if cpu == "host" and fingerprint == 0:
        cpu = ""

    def kernel_cpu_fingerprint():
        return fingerprint

    from numba.pycc import compiler as pycc_compiler

    cc = CC(MODULE.rsplit(".", 1)[1], source_module=sources[_DISTANCE])
    cc.output_dir = os.fspath(output_dir)
    if cpu:
        import llvmlite.binding as ll

        cc.target_cpu = ll.get_host_cpu_name() if cpu == "host" else cpu
    if output_file is not None:
        cc.output_file = output_file
    for name, (mod, sig) in EXPORTS.items():
        cc.export(name, sig)(getattr(sources[mod], name).py_func)
    cc.export("source_hash", "i8()")(kernel_source_hash)
    cc.export("cpu_fingerprint", "i8()")(kernel_cpu_fingerprint)
    Path(output_dir).mkdir(parents=True, exist_ok=True)
    # numba.pycc compiles every export with one set of flags and no way to release the
    # GIL; the Python wrapper of the NOGIL exports is built as numba's nogil=True builds it
    nogil = {getattr(sources[EXPORTS[name][0]], name).py_func for name in NOGIL}
    compile_extra = pycc_compiler.compile_extra

    def compile_nogil(typingctx, targetctx, func, args, return_type, flags, locals, **kw):
        if func in nogil:
            flags = flags.copy()
            flags.release_gil = True
        return compile_extra(typingctx, targetctx, func, args, return_type, flags, locals,
                             **kw)

    pycc_compiler.compile_extra = compile_nogil
    try:
        cc.compile()
    finally:
        pycc_compiler.compile_extra = compile_extra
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
            fp = int(mod.cpu_fingerprint()) if hasattr(mod, "cpu_fingerprint") else 0
            if built == source_hash() and fp in (0, cpu_fingerprint()):
                return mod, "aot", f"ahead-of-time ({Path(mod.__file__).name})"
            if built == source_hash():
                return None, "jit", ("JIT (numba): the ahead-of-time module was built for "
                                     "another CPU; rebuild it with `python setup.py build_ext "
                                     "--inplace` or reinstall")
            why = ("JIT (numba): the ahead-of-time module was built from other sources "
                   "than the installed ones; rebuild it with `python setup.py build_ext "
                   "--inplace` (editable install) or reinstall")
    return None, "jit", why


def _chosen() -> tuple[ModuleType | None, str, str]:
    global _choice
    if _choice is None:
        _choice = _choose()
    return _choice


def batch_kernel():
    """The ahead-of-time ``evaluate_range`` (releases the GIL) when this process uses the
    ahead-of-time module and it has one, else None (batches then run numba's JIT kernels)."""
    mod = _chosen()[0]
    return getattr(mod, "evaluate_range", None) if mod is not None else None


def batch_threads() -> int:
    """Threads of :func:`run_batch`: ``NUMBA_NUM_THREADS`` when set (the same cap as the
    JIT kernels'), else the CPUs this process may run on."""
    v = os.environ.get("NUMBA_NUM_THREADS", "").strip()
    if v.isdigit() and int(v) > 0:
        return int(v)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def run_batch(fn, ql, qr, params, pt, ints, outf, outi, outk, *, threads: int) -> None:
    """Run ``fn = batch_kernel()`` over every row of ql (N, n_left), qr (N, n_right) into
    outf (N, 8), outi (N, 4) and outk (N, 2, 5, 3) (key points; no rows: not wanted): in
    this thread, helped by ``threads - 1`` threads started for the call, each taking
    :data:`CHUNK` rows at a time. Rows are independent: the same bits as one call over all
    rows."""
    N = ql.shape[0]
    if threads <= 1 or N <= CHUNK:
        fn(ql, qr, 0, N, params, pt, ints, outf, outi, outk)
        return
    chunks = itertools.count()  # next() is atomic under the GIL
    errors: list[BaseException] = []

    def work() -> None:
        try:
            while True:
                k0 = next(chunks) * CHUNK
                if k0 >= N:
                    return
                fn(ql, qr, k0, min(N, k0 + CHUNK), params, pt, ints, outf, outi, outk)
        except BaseException as exc:  # pragma: no cover - the kernel raises nothing
            errors.append(exc)

    n_help = min(threads, (N + CHUNK - 1) // CHUNK) - 1
    helpers = [threading.Thread(target=work, name="dualarm-batch", daemon=True)
               for _ in range(n_help)]
    for t in helpers:
        t.start()
    work()
    for t in helpers:
        t.join()
    if errors:
        raise errors[0]


def kernels() -> ModuleType:
    """The module whose ``evaluate_one`` and ``key_points_serial`` this process uses:
    ``dualarm._kernels_aot`` when it matches the installed sources, else
    ``dualarm.distance._kernels`` (which imports numba). Chosen once per process."""
    return _module(_DISTANCE)


def policy_kernels() -> ModuleType:
    """The module whose ``policy_step``, ``policy_run`` and ``time_check`` this process
    uses: ``dualarm._kernels_aot`` when it matches the installed sources, else
    ``dualarm.monitor._kernels`` (which imports numba). Chosen once per process."""
    return _module(_POLICY)


def log_kernels() -> ModuleType:
    """The module whose ``format_rows`` this process uses: ``dualarm._kernels_aot`` when it
    matches the installed sources, else ``dualarm.logs._format`` (which imports numba).
    Chosen once per process."""
    return _module(_FORMAT)


def _module(fallback: str) -> ModuleType:
    mod = _impl.get(fallback)
    if mod is None:
        mod = _chosen()[0]
        if mod is None:
            mod = importlib.import_module(fallback)
        _impl[fallback] = mod
    return mod


def kernel_info() -> dict[str, str]:
    """Which kernel computes what in this process, and why.

    Returns
    -------
    dict
        ``"single"``: "aot" or "jit", the kernel of one configuration
        (``DualArmSystem.min_distance`` of one configuration with the exact method,
        ``distance_query``, ``key_points``, the monitor's tick); ``"batch"``: "aot" or
        "jit", the kernel of batches (``min_distance`` of arrays, replay, plots);
        ``"policy"``: "aot" or "jit", the policy loop (the monitor's step and run);
        ``"csv"``: "aot" or "jit", the CSV logs' number formatter;
        ``"detail"``: one sentence saying why (e.g. the ahead-of-time module is missing
        or was built from other sources; ``DUALARM_KERNEL=jit`` forces JIT).

    Examples
    --------
    >>> import dualarm
    >>> dualarm.kernel_info()["batch"] in ("aot", "jit")
    True
    """
    _, kind, why = _chosen()
    return {"single": kind, "batch": "aot" if batch_kernel() is not None else "jit",
            "policy": kind, "csv": kind, "detail": why}

"""The ahead-of-time kernels (dualarm._kernels_aot, built by setup.py) against
numba's JIT ones:
the same bits on random, out-of-limit and non-finite configurations (key-segment and
per-link systems), one configuration and batches split over threads; the choice between
them (source hash, DUALARM_KERNEL); and that a distance from it never imports numba."""

from __future__ import annotations

import importlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dualarm
from dualarm import _aot
from dualarm.distance import _kernels as K
from dualarm.distance import _layout as KP
from dualarm.distance.system import DualArmSystem


def _aot_module():
    """(the current AOT module or None, why not)."""
    try:
        mod = importlib.import_module(_aot.MODULE)
    except ImportError as exc:
        return None, (f"the ahead-of-time kernel is not built ({exc}): `pip install -e .` "
                      "or `python setup.py build_ext --inplace`")
    if mod.source_hash() != _aot.source_hash():
        return None, ("the ahead-of-time kernel was built from other sources: rebuild with "
                      "`python setup.py build_ext --inplace`")
    return mod, ""


AOT, WHY_NOT = _aot_module()
needs_aot = pytest.mark.skipif(AOT is None, reason=WHY_NOT)
SRC = str(Path(dualarm.__file__).resolve().parents[1])


def _iiwa14():
    pytest.importorskip("pybullet_data")
    pytest.importorskip("yourdfpy")
    from dualarm.geometry.presets import preset

    return preset("iiwa14").system


def _linked(hulls: str, band: float):
    from tests.support import box_links

    paper = DualArmSystem.paper()
    return paper.replace(links=(box_links(paper.left, hulls=hulls),
                                box_links(paper.right, hulls=hulls, seed=1)),
                         refine_band=band)


SYSTEMS = {
    "paper": lambda: DualArmSystem.paper(),
    "per-link-polytopes": lambda: _linked("all", 0.05),
    "per-link-fixed": lambda: _linked("fixed", float("inf")),
    "paper-all-radii": lambda: DualArmSystem.paper(
        pairs="all", radius=[[0.13, 0.115, 0.115, 0.099], [0.12, 0.11, 0.1, 0.09]]),
    "iiwa14": _iiwa14,
}


def _configs(rng, system, n):
    """n (left, right) rows: uniform over the limits widened by 0.3 rad (some outside),
    then a tenth with NaN/inf/-inf at a random joint of either arm or both, a few far
    beyond the sin/cos range (1e6 rad), and exact zeros."""
    lo = np.minimum(system.left.lower, system.right.lower) - 0.3
    up = np.maximum(system.left.upper, system.right.upper) + 0.3
    ql = rng.uniform(lo, up, (n, system.left.n_joints))
    qr = rng.uniform(lo, up, (n, system.right.n_joints))
    bad = rng.random(n) < 0.1
    for k in np.flatnonzero(bad):
        which = rng.integers(3)
        v = rng.choice([np.nan, np.inf, -np.inf])
        if which in (0, 2):
            ql[k, rng.integers(ql.shape[1])] = v
        if which in (1, 2):
            qr[k, rng.integers(qr.shape[1])] = v
    ql[:3] = 0.0
    qr[:3] = 0.0
    ql[3, 2] = 1e6
    qr[4, 5] = -1e6
    return ql, qr


@needs_aot
@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_evaluate_one_same_bits_as_jit(name):
    system = SYSTEMS[name]()
    kern = system.kernel
    rng = np.random.default_rng(71)
    ql, qr = _configs(rng, system, 1500)
    # strided joint vectors too (the monitor passes views): every other row via a view
    wide_l = np.zeros((ql.shape[0], ql.shape[1], 2))
    wide_l[..., 0] = ql
    sampled = KP.pack_single(kern._params, kern._pairs, np.array([1, 5, 7, 1]))
    cfgs = [kern.single_config(check_limits=True), kern.single_config(check_limits=False),
            sampled]
    statuses = set()
    for k in range(ql.shape[0]):
        left = wide_l[k, :, 0] if k % 2 else ql[k]
        for cfg in cfgs:
            ba = np.full(kern.buffer_size, 7.0)
            bj = np.full(kern.buffer_size, 7.0)
            ra = AOT.evaluate_one(left, qr[k], cfg, ba)
            rj = K.evaluate_one(left, qr[k], cfg, bj)
            assert np.array(ra[:2]).tobytes() == np.array(rj[:2]).tobytes(), (k, ra, rj)
            assert ra[2:] == rj[2:], (k, ra, rj)
            assert ba[:8].tobytes() == bj[:8].tobytes(), k
            statuses.add(ra[4])
    assert statuses == {0, 1, 2, 3, 4}  # ok, both non-finite, both out of limits: all seen


@needs_aot
@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_key_points_same_bits_as_jit(name):
    system = SYSTEMS[name]()
    rng = np.random.default_rng(72)
    ql, qr = _configs(rng, system, 300)
    for side, q in ((0, ql), (1, qr)):
        oa = np.empty((q.shape[0], 5, 3))
        oj = np.empty((q.shape[0], 5, 3))
        na = AOT.key_points_serial(q, system.kernel._params, side, oa)
        nj = K.key_points_serial(q, system.kernel._params, side, oj)
        assert na == nj == int((~np.isfinite(q).all(axis=1)).sum()) > 0
        assert oa.tobytes() == oj.tobytes()


@needs_aot
@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_batch_same_bits_as_jit(name):
    system = SYSTEMS[name]()
    kern = system.kernel
    rng = np.random.default_rng(74)
    n = 2 * _aot.CHUNK + 333  # three chunks over two threads, the last one short
    ql, qr = _configs(rng, system, n)
    runs = [np.array([0, 1, 1, 1]), np.array([0, 1, 1, 0]), np.array([1, 5, 7, 1])]
    fn = AOT.evaluate_range
    for ints in runs:
        rows = n if ints[0] == 0 else 400  # the sampled method: fewer rows
        a, b = ql[:rows], qr[:rows]
        outs = {}
        for how in ("aot-1", "aot-2", "aot-3", "jit-serial", "jit-parallel"):
            outf = np.full((rows, 8), 7.0)
            outi = np.full((rows, 4), 7, dtype=np.int64)
            outk = np.full((rows, 2, 5, 3), 7.0)
            if how.startswith("aot"):
                _aot.run_batch(fn, a, b, kern._params, kern._pairs, ints, outf, outi, outk,
                               threads=int(how[-1]))
            else:
                run = K.evaluate_serial if how == "jit-serial" else K.evaluate_parallel
                run(a, b, kern._params, kern._pairs, ints, outf, outi, outk)
            outs[how] = (outf.tobytes(), outi.tobytes(), outk.tobytes())
        assert len(set(outs.values())) == 1, (ints, {k: hash(v) for k, v in outs.items()})
    assert set(np.frombuffer(outs["aot-2"][1], dtype=np.int64).reshape(-1, 4)[:, 2]) == {
        0, 1, 2, 3, 4}


@needs_aot
def test_hull_distance_grid_same_bits_as_jit():
    """The shoulder pairs' proof (GJK over a grid of poses) ahead of time and JIT."""
    from dualarm.model.transforms import rotations_about

    rng = np.random.default_rng(4)
    A = rng.normal(0, 0.1, (40, 3))
    B = rng.normal(0, 0.1, (25, 3))
    TA = np.tile(np.eye(4), (7, 1, 1))
    TA[:, :3, :3] = rotations_about(np.array([0.0, 0.0, 1.0]), np.linspace(-3, 3, 7))
    TB = np.tile(np.eye(4), (5, 1, 1))
    TB[:, :3, 3] = np.array([0.3, 0.0, 0.0]) + rng.normal(0, 0.2, (5, 3))
    TB[0, :3, 3] = 0.0  # overlapping hulls: a bound of 0
    flat = [np.ascontiguousarray(x.reshape(-1)) for x in (A, TA[:, :3], B, TB[:, :3])]
    outs = []
    for fn in (AOT.hull_distance_grid, K.hull_distance_grid):
        out = np.full((7, 5), np.nan)
        fn(*flat, out)
        outs.append(out)
    assert outs[0].tobytes() == outs[1].tobytes()
    assert np.all(np.isfinite(outs[0])) and outs[0].min() <= 1e-9 < outs[0].max()


@needs_aot
def test_batch_kernel_releases_the_gil():
    """With a switch interval far longer than the test, a thread holding the GIL keeps it
    until it blocks: this thread can run while the other is in the kernel only if the
    kernel released it."""
    import threading
    import time

    system = DualArmSystem.paper()
    kern = system.kernel
    q = np.random.default_rng(75).uniform(-1, 1, (20000, 2, 7))
    ql, qr = np.ascontiguousarray(q[:, 0]), np.ascontiguousarray(q[:, 1])
    outf = np.empty((q.shape[0], 8))
    outi = np.empty((q.shape[0], 4), dtype=np.int64)
    ints = np.array([0, 1, 1, 1])
    started = threading.Event()
    done = []

    def run():
        started.set()
        for _ in range(20):
            AOT.evaluate_range(ql, qr, 0, q.shape[0], kern._params, kern._pairs, ints,
                               outf, outi, np.empty((0, 2, 5, 3)))
        done.append(True)

    old = sys.getswitchinterval()
    sys.setswitchinterval(1000.0)
    try:
        t = threading.Thread(target=run)
        t.start()
        started.wait()
        spins = 0
        while not done:
            spins += 1
            time.sleep(0)  # let the other thread take the GIL back
        t.join()
    finally:
        sys.setswitchinterval(old)
    assert spins > 0


@needs_aot
def test_the_public_api_uses_it_and_the_results_match_the_batch():
    if os.environ.get(_aot.ENV, "").strip().lower() not in ("", "auto"):
        pytest.skip(f"{_aot.ENV} is set: the JIT kernel is chosen")
    assert dualarm.kernel_info()["single"] == "aot"
    assert dualarm.kernel_info()["batch"] == "aot"
    system = DualArmSystem.paper()
    assert system.kernel.evaluate_one is AOT.evaluate_one
    q = np.random.default_rng(73).uniform(-1, 1, (50, 2, 7))
    batch = system.min_distance(q[:, 0], q[:, 1])  # JIT batch: same bits as single calls
    for k in range(q.shape[0]):
        one = system.min_distance(q[k, 0], q[k, 1])
        assert one.distance == batch.distance[k] and one.clearance == batch.clearance[k]
        assert (one.left_point == batch.left_point[k]).all()


def _run(code: str, **env) -> subprocess.CompletedProcess:
    e = {k: v for k, v in os.environ.items() if k != _aot.ENV}
    e.update(PYTHONPATH=SRC, **env)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=e, timeout=120, check=False)


DISTANCE = ("import sys\nfrom dualarm.cli import main\n"
            "main(['distance', '--left', '0,30,0,-60,0,45,0', '--right', '0,-30,0,60,0,-45,0',"
            " '--degrees', '--json'])\n"
            "print('numba' in sys.modules)\n")


@needs_aot
def test_dualarm_distance_never_imports_numba_with_it():
    p = _run(DISTANCE)
    assert p.returncode == 0, p.stderr
    out, numba_loaded = p.stdout.splitlines()
    assert numba_loaded == "False"
    forced = _run(DISTANCE, DUALARM_KERNEL="jit")
    assert forced.returncode == 0, forced.stderr
    out_jit, numba_loaded = forced.stdout.splitlines()
    assert numba_loaded == "True"
    assert json.loads(out) == json.loads(out_jit)  # same numbers, repr for repr


def test_import_dualarm_does_not_import_numba():
    p = _run("import sys, dualarm\nprint('numba' in sys.modules)\n"
             "dualarm.CollisionMonitor\nprint('numba' in sys.modules)\n")
    assert p.returncode == 0, p.stderr
    # the monitor's policy loop: ahead of time when built, else numba's JIT
    assert p.stdout.split() == ["False", "False" if AOT is not None else "True"]


def test_choice_env_and_stale_module(monkeypatch):
    monkeypatch.setenv(_aot.ENV, "jit")
    mod, kind, why = _aot._choose()
    assert (mod, kind) == (None, "jit") and "DUALARM_KERNEL=jit" in why
    monkeypatch.setenv(_aot.ENV, "fast")
    mod, kind, why = _aot._choose()
    assert (mod, kind) == (None, "jit") and "'fast'" in why
    monkeypatch.delenv(_aot.ENV)
    mod, kind, why = _aot._choose()
    assert kind == ("aot" if AOT is not None else "jit")
    if AOT is not None and AOT.cpu_fingerprint() != 0:  # built for this CPU, not another
        assert AOT.cpu_fingerprint() == _aot.cpu_fingerprint()
        here = _aot.cpu_fingerprint()
        monkeypatch.setattr(_aot, "cpu_fingerprint", lambda: here ^ 1)
        mod, kind, why = _aot._choose()
        assert (mod, kind) == (None, "jit") and "another CPU" in why
        monkeypatch.setattr(_aot, "cpu_fingerprint", lambda: here)
    real = _aot.source_hash()
    monkeypatch.setattr(_aot, "source_hash", lambda *a: real ^ 1)  # the sources changed
    mod, kind, why = _aot._choose()
    assert (mod, kind) == (None, "jit")
    assert ("other sources" in why) if AOT is not None else ("not built" in why)


def test_source_hash_covers_every_source_file(tmp_path):
    pkg = Path(_aot.__file__).parent
    for name in _aot.SOURCES:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(pkg / name, tmp_path / name)
    base = _aot.source_hash(tmp_path)
    assert base == _aot.source_hash() and 0 <= base < 2**63
    for name in _aot.SOURCES:
        data = (tmp_path / name).read_bytes()
        (tmp_path / name).write_bytes(data + b"# edit\n")
        assert _aot.source_hash(tmp_path) != base, name
        (tmp_path / name).write_bytes(data)
    assert _aot.source_hash(tmp_path) == base


def test_config_show_names_the_kernel(capsys):
    from dualarm.cli import main

    assert main(["config", "--show"]) == 0
    cap = capsys.readouterr()
    first = cap.err.splitlines()[0]   # on stderr: stdout is the description alone
    assert first.startswith("# kernel of one configuration: ")
    assert cap.out.startswith("# dualarm system description") and "kernel" not in cap.out
    info = dualarm.kernel_info()
    batch = "ahead-of-time" if info["batch"] == "aot" else "JIT (numba)"
    policy = "ahead-of-time" if info["policy"] == "aot" else "JIT (numba)"
    assert first.endswith(f"batches: {batch}; policy loop and CSV formatter: {policy}")
    assert dualarm.kernel_info()["detail"] in first


@pytest.mark.parametrize("kind", ["aot", "jit"])
def test_evaluate_one_refuses_a_config_it_cannot_read(kind):
    if kind == "aot" and AOT is None:
        pytest.skip(WHY_NOT)
    fn = AOT.evaluate_one if kind == "aot" else K.evaluate_one
    kern = DualArmSystem.paper().kernel
    cfg, buf, q = kern.single_config(), kern.new_buffer(), np.zeros(7)
    assert np.isfinite(fn(q, q, cfg, buf)[1])
    for bad in (cfg[:20].copy(), cfg[:int(cfg[5]) + 2].copy()):
        with pytest.raises(ValueError, match="config of the wrong size"):
            fn(q, q, bad, buf)
    with pytest.raises(ValueError, match="buffer or joint vector"):
        fn(q, q, cfg, buf[:10].copy())


@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_the_batch_gives_the_key_points_with_the_bits_of_key_points(name):
    """SystemKernel.evaluate(key_points=...) fills both arms' key points from the
    kinematics of the distance: the bits of SystemKernel.key_points (NaN rows included),
    over several chunks and threads, and the distances are those without the output."""
    system = SYSTEMS[name]()
    kern = system.kernel
    rng = np.random.default_rng(76)
    n = 2 * _aot.CHUNK + 333
    ql, qr = _configs(rng, system, n)
    kp = np.full((n, 2, 5, 3), 7.0)
    _, outf, outi = kern.evaluate(ql, qr, key_points=kp)
    _, outf0, outi0 = kern.evaluate(ql, qr)
    assert outf.tobytes() == outf0.tobytes() and outi.tobytes() == outi0.tobytes()
    assert kp[:, 0].tobytes() == kern.key_points("left", ql).tobytes()
    assert kp[:, 1].tobytes() == kern.key_points("right", qr).tobytes()
    assert np.isnan(kp[:, 0]).any() and np.isfinite(kp).any()


@pytest.mark.parametrize("bad", [np.empty((5, 2, 5, 3)), np.empty((4, 2, 5, 3), np.float32),
                                 np.empty((4, 5, 2, 3)), np.empty((4, 2, 5, 3, 1)),
                                 np.asfortranarray(np.empty((4, 2, 5, 3)))])
def test_the_batch_refuses_a_key_point_output_it_cannot_fill(bad):
    kern = DualArmSystem.paper().kernel
    q = np.zeros((4, 7))
    with pytest.raises(ValueError, match="key_points"):
        kern.evaluate(q, q, key_points=bad)
    ro = np.empty((4, 2, 5, 3))
    ro.flags.writeable = False
    with pytest.raises(ValueError, match="writable"):
        kern.evaluate(q, q, key_points=ro)


def test_commands_say_when_they_compute_with_jit_kernels(monkeypatch, capsys, tmp_path):
    from dualarm.cli import main

    args = ["distance", "--left", "0,30,0,-60,0,45,0", "--right", "0,-30,0,60,0,-45,0",
            "--degrees"]
    why = "JIT (numba): the ahead-of-time module is not built (no module named x)"
    monkeypatch.setattr(_aot, "_choice", (None, "jit", why))
    monkeypatch.setattr(_aot, "_impl", {})
    assert main(args) == 0
    err = capsys.readouterr().err
    assert err.startswith(f"dualarm distance: note: {why}; the first call of each kernel")
    assert main(["keygen", "--out", str(tmp_path / "keys")]) == 0  # computes nothing
    assert "note" not in capsys.readouterr().err
    monkeypatch.setattr(_aot, "_choice", None)
    monkeypatch.setattr(_aot, "_impl", {})
    assert main(args) == 0
    err = capsys.readouterr().err
    assert ("note: JIT" in err) == (AOT is None)

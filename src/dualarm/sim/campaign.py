"""``dualarm campaign``: every policy against every push, measured in the simulation.

The grid (:data:`GRID`): motions I, II, III x the tester's force limit 32, 60, 150, 300 N x
approach nominal (the push takes 5.5 s) or fast (0.6 s) x policies ``none`` (monitor not
applied: K stays 100 N/m), ``paper``, ``hysteresis``, ``smooth``, ``speed-aware``,
``repulsion``, ``combined`` (dualarm.monitor). Each run is one push of the motion by the
reacting tester (:meth:`HandParams.person` with that force limit; hand offsets x3, so the
force limit, not the scripted path, bounds the push), the paper's whole cycle: 0.5 s at
rest, the approach, 1.5 s of holding, 5 s bringing the hands back to the start, 1 s at
rest (nominal 13.5 s, fast 8.6 s simulated), so the clearance and contact columns cover
the way back too.

Per run (one row of ``campaign.csv``):

``min_clearance_m``, ``min_clearance_pair``
    The smallest true clearance of the contact geometry over the run, and where: for
    capsules the minimum over the 15 left-right capsule pairs that can move (all but
    AB-A'B', a constant 0.096 m on the paper mounting), not only the monitor's pairs, from
    the logged joint angles (negative = MuJoCo's soft-contact penetration); for meshes the
    smallest hull-to-hull distance between a left and a right link whose gap the motion
    can change (all but the shoulder pairs: base and link 1 of each arm for the LBR
    iiwa 14, ``dualarm.sim.model.shoulder_bodies``, whose gaps are constants of the
    mounting, 0.065-0.338 m); MuJoCo's ``mj_geomDistance`` every 10th tick,
    ``SimResult.min_geom_distance``; 0 or slightly negative when they touch); for the
    per-link shapes ("links") the same over those shapes (the shoulder pairs left out
    likewise: link 0 and link 1 of each LBR iiwa 7).
``df_m``
    df of the run (m): the preset's, or ``--threshold``.
``contact``
    MuJoCo reported a contact between a left and a right geom in some tick.
``peak_force_N``
    The largest resultant force of either hand of the tester.
``detections``, ``detected_s``, ``stiff_s``
    The monitor's entries into "detected", the time in that state and the time either
    arm was commanded stiffer than k_safe (s; the policy's own: the smooth ramp and the
    hysteresis release are stiff outside "detected" too; ``none``: the monitor runs but is
    not applied, so ``stiff_s`` is 0).
``dc_min_m``, ``reactions``, ``stop_s``, ``repulsion_max_N``, ``threshold_max_m``,
``first_contact_s``, ``wall_s``
    The monitor's own dc minimum (its pairs), the hands' back-offs, time in protective
    stop, the largest commanded repulsion force and speed-aware threshold, the first
    contact, and the run's wall and CPU time (the CPU time does not depend on how busy the
    machine is: its sum over the runs / the number of cores estimates an idle machine's
    wall time).

The system is a preset (``--preset``, default
:data:`dualarm.geometry.presets.DEFAULT_PRESET`, ``iiwa7-covered``: the paper's LBR iiwa 7
with radii that cover its housings, capsule contacts; ``iiwa14``: two LBR iiwa 14 with
radii fitted to their meshes; ``iiwa7-links``: the per-link model of the LBR iiwa 7, its
shapes as contacts), optionally with another df (``--threshold``), and the contact
geometry (``--geometry``) its meshes when it has them, else its per-link shapes when it
has them, else its capsules; ``--geometry links`` gives a key-segment preset the shapes of
the per-link preset of the same arms, so two models can be compared on one contact
geometry.

Runs are spread over processes (``--jobs``, default: the CPU count); a progress line on
stderr counts finished runs.
"""

from __future__ import annotations

import csv
import itertools
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from dualarm._files import write_text

__all__ = ["APPROACH_TIMES", "CAMPAIGN_COLUMNS", "GRID", "QUICK_GRID", "Grid", "RunSpec",
           "campaign_system",
           "run_campaign", "run_one"]

#: Approach (push) durations, s.
APPROACH_TIMES: dict[str, float] = {"nominal": 5.5, "fast": 0.6}
#: Times of a run around the approach, s: rest before, hold after, the way back (5 s
#: return + 1 s at rest: the rest of the motion's cycle, dualarm.sim.motions).
_REST, _HOLD, _BACK = 0.5, 1.5, 6.0
#: Hand offsets times this (the anchor overshoots: the force limit bounds the push).
OFFSET_SCALE = 3.0

CAMPAIGN_COLUMNS: tuple[str, ...] = (
    "motion", "policy", "force_limit_N", "approach", "preset", "geometry", "tester", "df_m",
    "min_clearance_m", "min_clearance_pair",
    "contact", "peak_force_N", "dc_min_m", "detections", "detected_s", "stiff_s",
    "reactions", "stop_s", "repulsion_max_N",
    "threshold_max_m", "first_contact_s", "duration_s", "wall_s", "cpu_s")


@dataclass(frozen=True)
class Grid:
    """The runs of a campaign: the product of these tuples."""

    motions: tuple[str, ...]
    forces: tuple[float, ...]
    approaches: tuple[str, ...]
    policies: tuple[str, ...]

    def specs(self, geometry: str = "capsules", tester: str = "person",
              preset: str = "paper", threshold: float | None = None) -> list[RunSpec]:
        return [RunSpec(m, p, float(f), a, geometry, tester, preset, threshold)
                for m, f, a, p in
                itertools.product(self.motions, self.forces, self.approaches, self.policies)]


GRID = Grid(("I", "II", "III"), (32.0, 60.0, 150.0, 300.0), ("nominal", "fast"),
            ("none", "paper", "hysteresis", "smooth", "speed-aware", "repulsion", "combined"))
#: A small subset for tests: motion III, fast approach, 150 N, three policies.
QUICK_GRID = Grid(("III",), (150.0,), ("fast",), ("none", "paper", "combined"))


@dataclass(frozen=True)
class RunSpec:
    """One run of the grid."""

    motion: str
    policy: str
    force_limit: float
    approach: str
    geometry: str = "capsules"
    tester: str = "person"
    preset: str = "paper"
    threshold: float | None = None  # m: df of the run; None: the preset's

    @property
    def duration(self) -> float:
        """Simulated time, s."""
        return _REST + APPROACH_TIMES[self.approach] + _HOLD + _BACK


#: Every left-right capsule pair but AB-A'B': both base segments are rigid on the bases,
#: so their clearance is a constant of the mounting (0.096 m on the paper mounting with
#: r = 0.07 m) and would mask every other value.
MOVING_PAIRS: tuple[tuple[int, int], ...] = tuple((i, j) for i in range(4) for j in range(4)
                                                  if (i, j) != (0, 0))


def _all_pairs_clearance(system, ql, qr):
    """Minimum clearance over the 15 capsule pairs that move (MOVING_PAIRS), (n,) m."""
    return system.replace(pairs=MOVING_PAIRS).min_distance(ql, qr, check_limits=False).clearance


_SYSTEMS: dict = {}


def campaign_system(name: str, threshold: float | None = None):
    """The system of a campaign's runs: preset ``name``, with df = ``threshold`` (m) when
    given; built once per process (so its MuJoCo model text is generated once)."""
    from dualarm.geometry.presets import preset

    key = (name, threshold)
    if key not in _SYSTEMS:
        system = preset(name).system
        _SYSTEMS[key] = system if threshold is None else system.replace(threshold=threshold)
    return _SYSTEMS[key]


def run_one(spec: RunSpec, system=None, *, gains=None) -> dict:
    """Simulate one run of the grid; returns its row (CAMPAIGN_COLUMNS).

    ``system``: default :func:`campaign_system` of ``spec.preset`` and ``spec.threshold``
    (dualarm.geometry.presets; built once per process). The motion comes from that
    system's motion table (iiwa 7 or iiwa 14). ``gains``: the impedance controller's
    (dualarm.sim.controller.ImpedanceGains; None: its defaults), e.g. another
    ``hold_stiffness`` of the protective stop."""
    import numpy as np

    from dualarm.logs import pair_code
    from dualarm.monitor.policy import StiffnessPolicy
    from dualarm.sim.motions import get_motion
    from dualarm.sim.run import simulate
    from dualarm.sim.tester import HandParams

    system = system or campaign_system(spec.preset, spec.threshold)
    t0 = time.perf_counter()
    c0 = time.process_time()
    mo = get_motion(spec.motion, system=system).variant(approach_time=APPROACH_TIMES[spec.approach],
                                         scale=OFFSET_SCALE)
    applied = spec.policy != "none"
    res = simulate(system, mo, spec.policy if applied else "paper", monitor=applied,
                   duration=spec.duration, progress=False,
                   hand=HandParams.person(spec.force_limit).with_(react=spec.tester == "person"),
                   gains=gains, geometry=spec.geometry)
    s = res.summary()
    log = res.log
    k_safe = StiffnessPolicy(kind=spec.policy if applied else "paper").k_safe
    if spec.geometry == "capsules":
        c = _all_pairs_clearance(system, log.q_left, log.q_right)
        k = int(np.argmin(c))
        clear = float(c[k])
        w = system.replace(pairs=MOVING_PAIRS).min_distance(log.q_left[k], log.q_right[k],
                                                            check_limits=False)
        where = pair_code(*(int(v) for v in w.pair))
    else:
        clear, where = float(res.min_geom_distance), res.min_geom_pair
    return {
        "motion": spec.motion, "policy": spec.policy, "force_limit_N": spec.force_limit,
        "approach": spec.approach, "preset": spec.preset, "geometry": spec.geometry,
        "tester": spec.tester, "df_m": float(system.threshold),
        "min_clearance_m": clear, "min_clearance_pair": where,
        "contact": bool(res.contact),
        "peak_force_N": float(max(s["force_left_max"], s["force_right_max"])),
        "dc_min_m": s["dc_min"], "detections": s["detections"],
        "detected_s": s["detected_time"], "stiff_s": _stiff_time(log, k_safe),
        "reactions": s["reactions"], "stop_s": s["stop_time"],
        "repulsion_max_N": s["repulsion_max"], "threshold_max_m": s["threshold_max"],
        "first_contact_s": s["first_contact"], "duration_s": spec.duration,
        "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
    }


def _stiff_time(log, k_safe: float) -> float:
    """Seconds of the run in which either arm was commanded stiffer than ``k_safe``."""
    import numpy as np

    if len(log) < 2:
        return 0.0
    stiff = np.maximum(log.stiffness_left, log.stiffness_right) > k_safe + 1e-9
    return float(np.count_nonzero(stiff) * (log.t[1] - log.t[0]))


def _fmt_cell(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.6g}"
    return str(v)


def _die_with_parent(parent: int) -> None:
    """Initializer of a campaign worker: it ends when the campaign's process does, however
    that ends (SIGTERM from `timeout` or systemd, SIGKILL), instead of simulating on as an
    orphan. Linux: the kernel's parent-death signal; elsewhere a thread that watches the
    parent."""
    import signal

    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        ok = libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        ok = False
    if os.getppid() != parent:   # the parent ended before the signal was set
        os._exit(1)
    if not ok:
        import threading

        def watch() -> None:
            while os.getppid() == parent:
                time.sleep(0.5)
            os._exit(1)

        threading.Thread(target=watch, daemon=True).start()


def _progress(done: int, total: int, t0: float) -> None:
    el = time.perf_counter() - t0
    n = int(30 * done / total) if total else 30
    tty = sys.stderr.isatty()
    if not tty and done not in (total, 1) and done % max(1, total // 10):
        return
    start, end = ("\r", "") if tty else ("", "\n")
    sys.stderr.write(f"{start}campaign [{'#' * n}{'.' * (30 - n)}] {done}/{total} runs "
                     f"({el:5.1f} s){end}")
    if tty and done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def run_campaign(out: str | os.PathLike, grid: Grid = GRID, *, jobs: int | None = None,
                 geometry: str | None = None, tester: str = "person",
                 preset: str = "iiwa7-covered", threshold: float | None = None,
                 progress: bool = True, figure: bool = True,
                 overwrite: bool = False) -> list[dict]:
    """Run the grid in parallel, write DIR/campaign.csv, DIR/campaign.md (and the figure).

    Parameters
    ----------
    out : path
        Output directory (created; an existing campaign.csv is not overwritten unless
        ``overwrite``).
    grid : Grid
    jobs : int, optional
        Worker processes (default ``os.cpu_count()``).
    geometry : "capsules", "meshes", "links" or None
        None: meshes when the preset's arms have them, else links for a per-link preset,
        else capsules (dualarm.sim.model.default_geometry). "links" on a key-segment
        preset: the shapes of the per-link preset of the same arms
        (dualarm.sim.model.link_shapes; ``iiwa7-links`` for ``iiwa7-covered``).
    preset : a name in dualarm.geometry.presets.PRESETS
        The system every run simulates (default "iiwa7-covered", DEFAULT_PRESET; meshes
        need URDF arms, e.g. "iiwa14").
    threshold : float, m, optional
        df of every run (default: the preset's).
    tester : "person" (reacting, the default) or "scripted" (the same hand without the
        reaction: it pushes at its force limit whatever it feels)
    progress, figure : bool
    overwrite : bool
        Replace campaign.csv, campaign.md and campaign.png if they exist (``--overwrite``).

    Returns
    -------
    list of dict, one row per run, in grid order.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "campaign.csv"
    if csv_path.exists() and not overwrite:
        raise FileExistsError(f"{csv_path} exists; nothing is overwritten unless "
                              "overwrite=True (`dualarm campaign --overwrite`)")
    if tester not in ("person", "scripted"):
        raise ValueError(f"Expected `tester` to be 'person' or 'scripted', got {tester!r}")
    from dualarm.geometry.presets import PRESETS

    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; expected one of {sorted(PRESETS)}")
    from dualarm.sim.model import GEOMETRIES, default_geometry, has_meshes, link_shapes

    if threshold is not None and not (isinstance(threshold, (int, float))
                                      and not isinstance(threshold, bool)
                                      and 0 < threshold < 1):
        raise ValueError(f"Expected `threshold` (df) to be a number in (0, 1) m, got "
                         f"{threshold!r}")
    threshold = None if threshold is None else float(threshold)
    system = campaign_system(preset, threshold)
    if geometry is None:
        geometry = default_geometry(system)
    if geometry not in GEOMETRIES:
        raise ValueError(f"Expected `geometry` to be one of {GEOMETRIES}, got {geometry!r}")
    if geometry == "meshes" and not (has_meshes(system.left) and has_meshes(system.right)):
        raise ValueError(f"the {preset} preset's arms have no collision meshes: use "
                         "geometry 'capsules' or a URDF preset (iiwa14)")
    if geometry == "links":
        link_shapes(system)  # ValueError when there is no per-link model of these arms
    specs = grid.specs(geometry, tester, preset, threshold)
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    rows: list[dict | None] = [None] * len(specs)
    t0 = time.perf_counter()
    if jobs == 1:
        for k, sp in enumerate(specs):
            rows[k] = run_one(sp, system)
            if progress:
                _progress(k + 1, len(specs), t0)
    else:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # no fork of a process holding MuJoCo/numba state
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx,
                                 initializer=_die_with_parent,
                                 initargs=(os.getpid(),)) as ex:
            # longest first (nominal runs), so the pool does not end on one long run
            order = sorted(range(len(specs)), key=lambda k: -specs[k].duration)
            futs = {ex.submit(run_one, specs[k]): k for k in order}
            for done, f in enumerate(as_completed(futs), 1):
                rows[futs[f]] = f.result()
                if progress:
                    _progress(done, len(specs), t0)
    wall = time.perf_counter() - t0
    with open(csv_path, "w" if overwrite else "x", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CAMPAIGN_COLUMNS)
        for r in rows:
            w.writerow([_fmt_cell(r[c]) for c in CAMPAIGN_COLUMNS])
    write_text(out / "campaign.md", format_campaign(rows, wall=wall, jobs=jobs))
    if figure:
        try:
            write_campaign_figure(rows, out / "campaign.png")
        except ImportError as exc:
            print(f"dualarm campaign: no figure ({exc})", file=sys.stderr)
    return rows  # type: ignore[return-value]


def withstands(rows: list[dict]) -> dict[str, list[str]]:
    """Per policy, the pushes (motion, force, approach) it kept the arms apart in."""
    out: dict[str, list[str]] = {}
    for r in rows:
        if not r["contact"] and r["min_clearance_m"] > 0:
            out.setdefault(r["policy"], []).append(
                f"{r['motion']}/{r['force_limit_N']:g} N/{r['approach']}")
    return out


def format_campaign(rows: list[dict], *, wall: float | None = None,
                    jobs: int | None = None) -> str:
    """campaign.md: a table per approach (policy x motion/force: min clearance, contact)."""
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    motions = list(dict.fromkeys(r["motion"] for r in rows))
    forces = list(dict.fromkeys(r["force_limit_N"] for r in rows))
    approaches = list(dict.fromkeys(r["approach"] for r in rows))
    geo = rows[0]["geometry"] if rows else "capsules"
    pre = rows[0].get("preset", "paper") if rows else "paper"
    df = rows[0].get("df_m") if rows else None
    tester = rows[0].get("tester", "person") if rows else "person"
    idx = {(r["policy"], r["motion"], r["force_limit_N"], r["approach"]): r for r in rows}
    lines = ["# Campaign: policies against pushes", ""]
    if wall is not None:
        cpu = sum(r.get("cpu_s", 0.0) for r in rows)
        lines += [f"{len(rows)} runs, {wall:.0f} s wall on {jobs} process(es) ({cpu:.0f} s CPU "
                  f"in the runs); system: preset {pre}; contact "
                  f"geometry: {geo}; tester: {tester}"
                  f"{f'; df = {df:g} m' if df is not None else ''}. Cell: min true clearance "
                  "(m) over the run, "
                  "**TOUCH** if MuJoCo reported a left-right contact; then the peak hand "
                  "force (N).", ""]
    for a in approaches:
        lines += [f"## Approach: {a} ({APPROACH_TIMES.get(a, float('nan'))} s)", ""]
        head = "| policy | " + " | ".join(f"{m} @ {f:g} N" for m in motions for f in forces)
        lines += [head + " |", "|---|" + "---|" * (len(motions) * len(forces))]
        for p in policies:
            cells = []
            for m in motions:
                for f in forces:
                    r = idx.get((p, m, f, a))
                    if r is None:
                        cells.append("")
                        continue
                    c = "**TOUCH**" if r["contact"] else f"{r['min_clearance_m']:.3f}"
                    cells.append(f"{c} / {r['peak_force_N']:.0f}")
            lines.append(f"| {p} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Which pushes each policy withstands (no contact)", ""]
    w = withstands(rows)
    total = len(motions) * len(forces) * len(approaches)
    for p in policies:
        ok = w.get(p, [])
        cells = [f"{r['motion']}/{r['force_limit_N']:g} N/{r['approach']}" for r in rows
                 if r["policy"] == p]
        lost = [c for c in cells if c not in ok]
        text = f"- **{p}**: {len(ok)} of {total}"
        if ok and lost:  # name the shorter list
            text += (f"; touches in {', '.join(lost)}" if len(lost) <= len(ok)
                     else f": {', '.join(ok)}")
        lines.append(text)
    lines.append("")
    if rows and "stiff_s" in rows[0]:
        lines += ["## Per policy", "",
                  "| policy | runs | contacts | min clearance (m) | peak force (N) | "
                  "detections (mean) | time stiff (s, mean) |", "|---|---|---|---|---|---|---|"]
        for p in policies:
            rs = [r for r in rows if r["policy"] == p]
            n = len(rs)
            lines.append(
                f"| {p} | {n} | {sum(bool(r['contact']) for r in rs)} | "
                f"{min(r['min_clearance_m'] for r in rs):.3f} | "
                f"{max(r['peak_force_N'] for r in rs):.0f} | "
                f"{sum(r['detections'] for r in rs) / n:.1f} | "
                f"{sum(r['stiff_s'] for r in rs) / n:.2f} |")
        lines.append("")
    return "\n".join(lines)


def write_campaign_figure(rows: list[dict], path) -> Path:
    """Per policy: min true clearance (colour; x = contact) over motion/approach x force,
    and the peak hand force."""
    import numpy as np

    from dualarm._figures import new_figure, save_png

    policies = list(dict.fromkeys(r["policy"] for r in rows))
    motions = list(dict.fromkeys(r["motion"] for r in rows))
    forces = list(dict.fromkeys(r["force_limit_N"] for r in rows))
    approaches = list(dict.fromkeys(r["approach"] for r in rows))
    ylab = [f"{m} {a}" for m in motions for a in approaches]
    idx = {(r["policy"], r["motion"], r["force_limit_N"], r["approach"]): r for r in rows}
    fig = new_figure(figsize=(2.3 * len(policies) + 1, 6.5), layout="constrained")
    axes = fig.subplots(2, len(policies), squeeze=False, sharey=True)
    for c, p in enumerate(policies):
        clr = np.full((len(ylab), len(forces)), np.nan)
        pk = np.full_like(clr, np.nan)
        touch = np.zeros_like(clr, dtype=bool)
        for i, (m, a) in enumerate(itertools.product(motions, approaches)):
            for j, f in enumerate(forces):
                r = idx.get((p, m, f, a))
                if r is not None:
                    clr[i, j] = r["min_clearance_m"]
                    pk[i, j] = r["peak_force_N"]
                    touch[i, j] = r["contact"]
        ax = axes[0, c]
        im = ax.imshow(clr, vmin=0.0, vmax=0.3, cmap="viridis", aspect="auto")
        for i, j in zip(*np.nonzero(touch), strict=True):
            ax.text(j, i, "x", ha="center", va="center", color="red", fontsize=14,
                    fontweight="bold")
        ax.set_title(p, fontsize=9)
        ax2 = axes[1, c]
        im2 = ax2.imshow(pk, vmin=0.0, vmax=300.0, cmap="magma", aspect="auto")
        if clr.size <= 12:   # a small grid: the values in the cells, to read, not guess
            for i, j in itertools.product(range(clr.shape[0]), range(clr.shape[1])):
                if np.isfinite(clr[i, j]) and not touch[i, j]:
                    ax.text(j, i, f"{clr[i, j]:.3f}", ha="center", va="center",
                            color="w", fontsize=7)
                if np.isfinite(pk[i, j]):
                    ax2.text(j, i, f"{pk[i, j]:.0f}", ha="center", va="center",
                             color="w", fontsize=7)
        for a_ in (ax, ax2):
            a_.set_xticks(range(len(forces)), [f"{f:g}" for f in forces], fontsize=7)
            a_.set_yticks(range(len(ylab)), ylab, fontsize=7)
        ax2.set_xlabel("force limit (N)", fontsize=8)
    fig.colorbar(im, ax=axes[0, :].tolist(), label="min clearance (m); x = contact")
    fig.colorbar(im2, ax=axes[1, :].tolist(), label="peak hand force (N)")
    what = "; ".join(dict.fromkeys(f"{r['preset']}, {r['tester']} tester, df {r['df_m']:g} m"
                                   for r in rows if {"preset", "tester", "df_m"} <= set(r)))
    fig.suptitle("Campaign: min true clearance and contact (top),\npeak force on the "
                 "tester's hand (bottom)" + (f"\n{what}" if what else ""), fontsize=10)
    return save_png(fig, path, dpi=110)





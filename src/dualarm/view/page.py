"""The browser page of ``dualarm view``, built with viser (imported lazily, extra "view").

One :class:`ViewPage` holds a viser server and the scene/GUI handles; :meth:`ViewPage.draw`
puts a :class:`dualarm.view.frames.Frame` on it. Nothing on the page can change the monitor:
the only controls (replay mode) move the local time cursor.
"""

from __future__ import annotations

import html
import math
import threading

import numpy as np

from dualarm._optional import require
from dualarm.view.frames import STATE_COLORS, Frame

__all__ = ["PAGE_STALE_AFTER", "ViewPage", "capsule_mesh", "capsules_mesh", "import_viser"]

LEFT_COLOR = (217, 115, 13)    # the simulation's and the figures' left arm (orange)
RIGHT_COLOR = (31, 111, 180)   # and right arm (blue)
SPEEDS = ("0.1x", "0.25x", "0.5x", "1x", "2x", "5x", "10x")
#: Strip chart window, s, and the most points sent per curve.
WINDOW = 10.0
#: Live: the browser greys dc and state when this process has not updated them for this
#: long, s (the live loop updates them several times a second, data or not).
PAGE_STALE_AFTER = 2.0
MAX_POINTS = 1000


def import_viser():
    """The viser module, or ImportError with the one-line install hint."""
    return require("viser", extra="view", what="the viewer")


def _sphere(n_lat: int = 8, n_lon: int = 14) -> tuple[np.ndarray, np.ndarray]:
    """Unit sphere (V, 3), faces (F, 3), latitude-longitude, outward winding."""
    th = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    ring = np.stack([np.sin(th)[:, None] * np.cos(ph), np.sin(th)[:, None] * np.sin(ph),
                     np.cos(th)[:, None] * np.ones_like(ph)], axis=-1).reshape(-1, 3)
    v = np.vstack([[0, 0, 1], ring, [0, 0, -1]])
    f = []
    for j in range(n_lon):
        f.append((0, 1 + j, 1 + (j + 1) % n_lon))
    for i in range(n_lat - 2):
        a, b = 1 + i * n_lon, 1 + (i + 1) * n_lon
        for j in range(n_lon):
            j2 = (j + 1) % n_lon
            f.append((a + j, b + j, b + j2))
            f.append((a + j, b + j2, a + j2))
    last = len(v) - 1
    a = 1 + (n_lat - 2) * n_lon
    for j in range(n_lon):
        f.append((a + j, last, a + (j + 1) % n_lon))
    return v, np.asarray(f, dtype=np.uint32)


def _tube(n: int = 14) -> tuple[np.ndarray, np.ndarray]:
    """Open unit cylinder along z from 0 to 1, radius 1."""
    ph = np.linspace(0, 2 * np.pi, n, endpoint=False)
    c = np.stack([np.cos(ph), np.sin(ph)], axis=-1)
    v = np.vstack([np.c_[c, np.zeros(n)], np.c_[c, np.ones(n)]])
    f = []
    for j in range(n):
        j2 = (j + 1) % n
        f.append((j, j2, n + j2))
        f.append((j, n + j2, n + j))
    return v, np.asarray(f, dtype=np.uint32)


_SPHERE = _sphere()
_TUBE = _tube()


def _frame_to(d: np.ndarray) -> np.ndarray:
    """A rotation (3, 3) whose z column is the unit vector d."""
    z = d / np.linalg.norm(d)
    a = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def capsule_mesh(points: np.ndarray, radii) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh of the capsules of the key segments (union of tubes and end spheres).

    Parameters
    ----------
    points : (5, 3) m, key points A..E
    radii : (4,) m, radius of each segment AB..DE (segments with r <= 0 are skipped)

    Returns
    -------
    vertices (V, 3) float32 m, faces (F, 3) uint32
    """
    points = np.asarray(points, dtype=np.float64)
    return capsules_mesh(points[:-1], points[1:], radii)


def capsules_mesh(starts: np.ndarray, ends: np.ndarray, radii) -> tuple[np.ndarray,
                                                                        np.ndarray]:
    """Triangle mesh of k capsules (tubes and end spheres): segment starts[i]..ends[i]
    ((k, 3) each, m) of radius radii[i] ((k,), m; r <= 0 or a non-finite end is skipped).

    Returns vertices (V, 3) float32 m, faces (F, 3) uint32.
    """
    vs, fs = [], []
    off = 0
    sv, sf = _SPHERE
    tv, tf = _TUBE
    for k in range(len(radii)):
        r = float(radii[k])
        p0, p1 = starts[k], ends[k]
        if r <= 0 or not np.isfinite([p0, p1]).all():
            continue
        d = p1 - p0
        for p in (p0, p1):
            vs.append(sv * r + p)
            fs.append(sf + off)
            off += len(sv)
        length = float(np.linalg.norm(d))
        if length > 1e-9:
            R = _frame_to(d)
            vs.append((tv * np.array([r, r, length])) @ R.T + p0)
            fs.append(tf + off)
            off += len(tv)
    if not vs:
        return np.zeros((3, 3), np.float32), np.array([[0, 1, 2]], np.uint32)
    return np.vstack(vs).astype(np.float32), np.vstack(fs).astype(np.uint32)


def _wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (3, 3)."""
    m = R
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def _old_data(fault: str) -> bool:
    """Whether a tick's fault is the watchdog's (``stale_*``, ``missing_*``): an arm's data
    is old or missing, so dc, d and the pair are of its last pose, not of now."""
    return fault.startswith(("stale_", "missing_"))


def _num(v: float, fmt: str, unit: str) -> str:
    return f"{v:{fmt}} {unit}" if np.isfinite(v) else "unknown"


def _decimate(t: np.ndarray, *ys: np.ndarray) -> tuple[np.ndarray, ...]:
    n = t.shape[0]
    if n <= MAX_POINTS:
        return (t, *ys)
    idx = np.linspace(0, n - 1, MAX_POINTS).astype(np.int64)
    return (t[idx], *(y[idx] for y in ys))


def _no_share(*_args, **_kw) -> None:
    """Replaces ViserServer.request_share_url: no tunnel, ever."""
    return None


class ViewPage:
    """The viser page: both arms, the closest pair, dc, the strip charts and the counters.

    Parameters
    ----------
    system : DualArmSystem (bases, radii, df; ``links`` with meshes of URDF arms)
    host, port : where to serve (port 0: any free port, see :attr:`port`)
    title : str, shown at the top
    replay : (t_start, t_end, dt) s, or None (live: no controls at all)

    Live, the page greys its own dc and state in the browser when this process has not
    updated them for :data:`PAGE_STALE_AFTER` s (a CSS animation restarted by every
    update, so it needs no script and works when this process is frozen or gone): a
    viewer that stops never leaves "safe" on the page.
    """

    def __init__(self, system, *, host: str, port: int, title: str,
                 replay: tuple[float, float, float] | None = None) -> None:
        viser = import_viser()
        self.system = system
        self.live = replay is None
        self._updates = 0
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.port = int(self.server.get_port())
        self._stop_thread: threading.Thread | None = None
        srv = self.server
        # viser answers a client's "share" request by opening a public tunnel through its
        # share server: never from this page (read-only, loopback, no network)
        srv.request_share_url = _no_share
        srv.gui.configure_theme(control_width="large", show_logo=False,
                                show_share_button=False, dark_mode=False)
        srv.gui.set_panel_label("dualarm view")
        srv.scene.set_up_direction("+z")
        self._setup_scene()
        gui = srv.gui
        self._title = title
        self.header = gui.add_markdown(self._header_md(""))
        self.error = gui.add_html("", visible=False)
        self.trust = gui.add_html("", visible=False)
        self.trust_kind = ""
        self.big = gui.add_html(self._big_html(None))
        self.details = gui.add_markdown("waiting for data ...")
        self.playing = False
        self.speed = 1.0
        self.slider = None
        if replay is not None:
            t0, t1, dt = replay
            with gui.add_folder("Replay (this page only)"):
                self.slider = gui.add_slider("t (s)", min=t0, max=max(t1, t0 + dt),
                                             step=dt, initial_value=t0)
                self.play_button = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
                self.speed_box = gui.add_dropdown("speed", SPEEDS, initial_value="1x")

            @self.play_button.on_click
            def _(_event) -> None:
                self.playing = not self.playing
                self.play_button.label = "Pause" if self.playing else "Play"
                self.play_button.icon = (viser.Icon.PLAYER_PAUSE if self.playing
                                         else viser.Icon.PLAYER_PLAY)

            @self.speed_box.on_update
            def _(_event) -> None:
                self.speed = float(self.speed_box.value.rstrip("x"))

        up = viser.uplot
        empty = (np.zeros(2), np.full(2, np.nan), np.full(2, np.nan))
        self.chart_dc = gui.add_uplot(
            empty, (up.Series(label="t (s)"),
                    up.Series(label="dc (m)", stroke="black", width=2),
                    up.Series(label="df (m)", stroke="red", width=1.5, dash=(6.0, 4.0))),
            title=f"clearance dc and threshold df, last {WINDOW:g} s",
            scales={"x": up.Scale(time=False, auto=True), "y": up.Scale(auto=True)},
            axes=(up.Axis(label="t (s)"), up.Axis(label="m")), aspect=2.0)
        self.chart_k = gui.add_uplot(
            empty, (up.Series(label="t (s)"),
                    up.Series(label="K left (N/m)", stroke="#d9730d", width=2),
                    up.Series(label="K right (N/m)", stroke="#1f6fb4", width=2,
                              dash=(4.0, 3.0))),
            title="commanded Cartesian stiffness",
            scales={"x": up.Scale(time=False, auto=True), "y": up.Scale(auto=True)},
            axes=(up.Axis(label="t (s)"), up.Axis(label="N/m")), aspect=2.5)
        self.counters = gui.add_markdown("")

    # -- scene --------------------------------------------------------------------------
    def set_system(self, system) -> None:
        """Draw another system from now on (e.g. the monitor's, once it is known): the
        arms, capsules and meshes of the scene are rebuilt."""
        for h in self._arms.values():
            for key in ("axis", "points", "capsules"):
                if key in h:
                    h[key].remove()
            for _, mh in h["meshes"]:
                mh.remove()
        self._closest.remove()
        self._witness.remove()
        self.system = system
        self._setup_scene()

    def _setup_scene(self) -> None:
        sc = self.server.scene
        sysm = self.system
        sc.add_grid("/floor", width=2.0, height=2.0, cell_size=0.1, plane="xy",
                    position=(0.0, 0.0, 0.0))
        sc.add_frame("/O_base", axes_length=0.15, axes_radius=0.006)
        bases = np.array([sysm.base_left[:3, 3], sysm.base_right[:3, 3]])
        c = bases.mean(axis=0) + np.array([0.0, 0.0, 0.3])
        cam = self.server.initial_camera
        cam.look_at = c
        cam.position = c + np.array([1.45, -1.25, 0.75])
        self._radii = np.asarray(sysm.radii, dtype=np.float64).reshape(2, 4)
        self._arms = {}
        for k, (side, color) in enumerate((("left", LEFT_COLOR), ("right", RIGHT_COLOR))):
            h = {}
            h["axis"] = sc.add_line_segments(
                f"/{side}/key_segments", points=np.zeros((4, 2, 3), np.float32),
                colors=color, thickness=5.0, thickness_units="screen", visible=False)
            h["points"] = sc.add_point_cloud(
                f"/{side}/key_points", points=np.zeros((5, 3), np.float32),
                colors=color, point_size=0.035, point_shape="circle", visible=False)
            caps = sysm.links[k] if sysm.model == "per-link" else ()
            if caps:   # the shapes a per-link system judges: one capsule per link
                h["link_caps"] = caps
                v, f = capsules_mesh(np.zeros((len(caps), 3)), np.zeros((len(caps), 3)),
                                     [c.radius for c in caps])
                h["capsules"] = sc.add_mesh_simple(f"/{side}/link_capsules", v, f,
                                                   color=color, opacity=0.35, visible=False)
            elif (self._radii[k] > 0).any():
                v, f = capsule_mesh(np.zeros((5, 3)), self._radii[k])
                h["capsules"] = sc.add_mesh_simple(f"/{side}/capsules", v, f, color=color,
                                                   opacity=0.35, visible=False)
            arm = sysm.left if side == "left" else sysm.right
            base = sysm.base_left if side == "left" else sysm.base_right
            links = tuple(getattr(arm, "links", ()) or ())
            meshes = []
            for li, link in enumerate(links):
                for mi, (mv, mf) in enumerate(getattr(link, "meshes", ()) or ()):
                    mh = sc.add_mesh_simple(
                        f"/{side}/meshes/{link.name}_{mi}", np.asarray(mv, np.float32),
                        np.asarray(mf, np.uint32), color=tuple(int(0.6 * x + 90)
                                                               for x in color),
                        opacity=0.55, visible=False)
                    meshes.append((li, mh))
            h["meshes"] = meshes
            h["arm"] = arm
            h["base"] = np.asarray(base)
            self._arms[side] = h
        self._closest = sc.add_line_segments(
            "/closest_pair", points=np.zeros((1, 2, 3), np.float32),
            colors=STATE_COLORS["unknown"], thickness=7.0, thickness_units="screen",
            visible=False)
        self._witness = sc.add_point_cloud(
            "/witness_points", points=np.zeros((2, 3), np.float32),
            colors=STATE_COLORS["unknown"], point_size=0.03, point_shape="diamond",
            visible=False)

    # -- text ---------------------------------------------------------------------------
    def _big_html(self, fr: Frame | None, stale: str = "") -> str:
        """The dc and state block; live, with the browser-side staleness cover (a new
        element at every update, so its animation starts again)."""
        self._updates += 1
        block = self._dc_html(fr, stale)
        if not self.live:
            return block
        after = f"{PAGE_STALE_AFTER:g}"
        return ('<style>@keyframes dualarm-stale{from{opacity:0}to{opacity:1}}</style>'
                f'<div style="position:relative" data-update="{self._updates}">{block}'
                '<div id="dualarm-stale" style="position:absolute;inset:-2px;opacity:0;'
                f'animation:dualarm-stale 0.01s linear {after}s forwards;'
                'background:rgb(225,225,225);color:rgb(80,80,80);font:700 18px sans-serif;'
                'display:flex;align-items:center;justify-content:center;text-align:center">'
                f'dc unknown: this page has had no update for {after} s (the viewer '
                'stopped or is stuck; everything on the page is old)</div></div>')

    @staticmethod
    def _dc_html(fr: Frame | None, stale: str = "") -> str:
        if fr is None or stale:
            color, text = STATE_COLORS["unknown"], "dc unknown"
            sub = html.escape(stale or "no data yet")
        elif _old_data(fr.fault):
            # an arm's data is old or missing: the dc judged is of its last pose, not now
            color = STATE_COLORS.get(fr.state, STATE_COLORS["unknown"])
            text = "dc unknown"
            arm = fr.fault.split("_", 1)[1]
            last = (f"; {fr.dc:.4f} m on its last pose, not the present one"
                    if np.isfinite(fr.dc) else "")
            sub = (f"state {html.escape(fr.state)} · fault {html.escape(fr.fault)} (the "
                   f"{html.escape(arm)} arm's data is {'missing' if fr.fault[0] == 'm' else 'old'}"
                   f"{last})")
        else:
            color = STATE_COLORS.get(fr.state, STATE_COLORS["unknown"])
            text = f"dc = {fr.dc:.4f} m" if np.isfinite(fr.dc) else "dc unknown"
            sub = f"state {html.escape(fr.state)}" + (
                f" · fault {html.escape(fr.fault)}" if fr.fault else "")
        rgb = "rgb({},{},{})".format(*color)
        return (f'<div id="dualarm-dc" style="font-size:42px;font-weight:700;color:{rgb};'
                f'line-height:1.1;font-family:sans-serif">{text}</div>'
                f'<div id="dualarm-state" style="font-size:18px;color:{rgb};'
                f'font-family:sans-serif">{sub}</div>')

    def _header_md(self, system: str) -> str:
        line = (f"**{html.escape(self._title, quote=False)}** · read-only: this page cannot "
                "change the monitor")
        return line + (f"  \nsystem: {html.escape(system, quote=False)}" if system else "")

    def show_system(self, label: str) -> None:
        """Name the system the page draws and judges with under the title, e.g. ``preset
        iiwa7-covered (sha256 a7d5eaa09a4e)``; live, the monitor's once it is known."""
        self.header.content = self._header_md(label)

    def show_error(self, message: str) -> None:
        """Show a red banner with ``message`` ("" hides it)."""
        if not message:
            self.error.visible = False
            return
        self.error.content = (
            '<div id="dualarm-error" style="background:#fde2e2;color:#8a1010;border:2px '
            'solid #c62828;padding:8px;font-family:sans-serif;font-size:15px">'
            f"<b>Error:</b> {html.escape(message)}</div>")
        self.error.visible = True

    def show_trust(self, kind: str) -> None:
        """Say whether the live status stream is authenticated: ``kind`` "verified" (signed
        with the status key and checked), "unsigned" (not authenticated: a warning that
        stays on the page) or "" (hidden: replay, or nothing received yet)."""
        if kind == self.trust_kind:
            return
        self.trust_kind = kind
        if not kind:
            self.trust.visible = False
            return
        if kind == "verified":
            self.trust.content = (
                '<div id="dualarm-trust" style="color:#1b5e20;font-family:sans-serif;'
                'font-size:14px">status stream signed and verified (status key)</div>')
        elif kind == "unsigned":
            self.trust.content = (
                '<div id="dualarm-trust" style="background:#fff3cd;color:#7a4b00;border:2px '
                'solid #e0a800;padding:8px;font-family:sans-serif;font-size:15px">'
                "<b>UNSIGNED status stream:</b> not authenticated. Any process that can send "
                "to this viewer could show a forged state. Run the monitor with --key-file "
                "and this viewer with --key-file (the status key).</div>")
        else:
            raise ValueError(f"Expected `kind` 'verified', 'unsigned' or '', got {kind!r}")
        self.trust.visible = True

    def show_unknown(self, why: str) -> None:
        """Mark everything unknown (stale stream, no data): grey, never 'safe'; the details
        of the last status (d, the closest pair, the commands) are withdrawn too."""
        self.big.content = self._big_html(None, why)
        self.details.content = (f"d, the closest pair and the commanded stiffness: unknown "
                                f"({why})")
        self._closest.visible = False
        self._witness.visible = False

    # -- drawing ------------------------------------------------------------------------
    def draw(self, fr: Frame, *, history: dict | None = None, notes: str = "") -> None:
        """Put a frame on the page.

        history : {"t": (m,) s, "dc": (m,) m, "k_left": (m,), "k_right": (m,) N/m, and
            optionally "df": (m,) m, the threshold in effect (default: the frame's df)} over the
        strip chart window; notes : markdown shown under the counters.
        """
        with self.server.atomic():
            for side, kp in (("left", fr.key_left), ("right", fr.key_right)):
                self._draw_arm(side, kp, fr.q_left if side == "left" else fr.q_right)
            color = STATE_COLORS.get(fr.state, STATE_COLORS["unknown"])
            if fr.witness_left is not None and fr.witness_right is not None:
                pts = np.stack([fr.witness_left, fr.witness_right]).astype(np.float32)
                self._closest.points = pts[None]
                self._closest.colors = np.broadcast_to(np.array(color, np.uint8), (1, 2, 3))
                self._closest.visible = True
                self._witness.points = pts
                self._witness.colors = np.broadcast_to(np.array(color, np.uint8), (2, 3))
                self._witness.visible = True
            else:
                self._closest.visible = False
                self._witness.visible = False
            self.big.content = self._big_html(fr)
            self.details.content = self._details_md(fr)
            if history is not None:
                df = history.get("df")
                if df is None:
                    df = np.full_like(np.asarray(history["t"], dtype=np.float64), fr.df)
                t, dc, kl, kr, df = _decimate(history["t"], history["dc"], history["k_left"],
                                              history["k_right"], df)
                if t.size < 2:
                    t = np.r_[t, t + 1e-3] if t.size else np.zeros(2)
                    dc, kl, kr, df = (np.resize(x, 2) if x.size else np.full(2, np.nan)
                                      for x in (dc, kl, kr, df))
                self.chart_dc.data = (t, dc, df)
                self.chart_k.data = (t, kl, kr)
            self.counters.content = self._counters_md(fr) + (("\n\n" + notes) if notes else "")

    def _draw_arm(self, side: str, kp, q) -> None:
        h = self._arms[side]
        if kp is None:
            h["axis"].visible = False
            h["points"].visible = False
            if "capsules" in h:
                h["capsules"].visible = False
            for _, mh in h["meshes"]:
                mh.visible = False
            return
        seg = np.stack([kp[:-1], kp[1:]], axis=1).astype(np.float32)
        h["axis"].points = seg
        h["axis"].visible = True
        h["points"].points = kp.astype(np.float32)
        h["points"].visible = True
        if "link_caps" in h:   # the links' capsules where the arm's angles are known
            mesh = self.link_capsules(side, q)
            if mesh is None:
                h["capsules"].visible = False
            else:
                h["capsules"].vertices, h["capsules"].faces = mesh
                h["capsules"].visible = True
        elif "capsules" in h:
            v, f = capsule_mesh(kp, self._radii[0 if side == "left" else 1])
            h["capsules"].vertices = v
            h["capsules"].faces = f
            h["capsules"].visible = True
        if h["meshes"]:
            if q is None:
                for _, mh in h["meshes"]:
                    mh.visible = False
                return
            poses = h["base"] @ h["arm"].link_poses(np.asarray(q), check_limits=False)
            for li, mh in h["meshes"]:
                T = poses[li]
                mh.position = T[:3, 3]
                mh.wxyz = _wxyz(T[:3, :3])
                mh.visible = True

    def link_capsules(self, side: str, q) -> tuple[np.ndarray, np.ndarray] | None:
        """The mesh (vertices (V, 3) float32 m in O_base, faces (F, 3) uint32) of a per-link
        system's capsules of one arm at joint angles ``q`` ((n,), rad), each fixed in its
        link's chain frame; None when ``q`` is unknown or not finite, or the system has no
        links."""
        h = self._arms[side]
        caps = h.get("link_caps")
        if not caps or q is None:
            return None
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (h["arm"].n_joints,) or not np.isfinite(q).all():
            return None
        F = h["base"] @ h["arm"].frames(q, check_limits=False)
        starts = np.array([F[c.frame, :3, :3] @ c.start + F[c.frame, :3, 3] for c in caps])
        ends = np.array([F[c.frame, :3, :3] @ c.end + F[c.frame, :3, 3] for c in caps])
        return capsules_mesh(starts, ends, [c.radius for c in caps])

    @staticmethod
    def _details_md(fr: Frame) -> str:
        # an arm's data old or missing: d and the pair are of its last pose, not now
        old = " (of the last pose)" if _old_data(fr.fault) else ""
        lines = [
            f"t = {fr.t:.3f} s · d = {_num(fr.d, '.4f', 'm')}{old} · "
            f"df = {_num(fr.df, '.3f', 'm')}",
            (f"closest pair{old}: {fr.link_pair} (key segments {fr.pair_name or 'unknown'})"
             if fr.link_pair else f"closest pair{old}: {fr.pair_name or 'unknown'}"),
            f"stiffness: left {_num(fr.stiffness_left, '.0f', 'N/m')}, right "
            f"{_num(fr.stiffness_right, '.0f', 'N/m')}",
            f"fault: {fr.fault or 'none'}",
        ]
        if fr.extras:
            ex = ", ".join(f"{k} = {v:.12g}" for k, v in fr.extras.items())
            lines.append(f"other columns (units as in the log): {ex}")
        return "  \n".join(lines)

    @staticmethod
    def _counters_md(fr: Frame) -> str:
        c = fr.counters
        if not c:
            return ""
        drops = ", ".join(f"{k} {v}" for k, v in c["drops"].items()) or "none"
        faults = ", ".join(f"{k} {v}" for k, v in c["faults"].items()) or "none"
        return (f"**service** (tick {c['tick']}): received {c['received']} datagrams, dropped "
                f"{c['dropped']} ({drops})  \nticks in fault: {faults}  \nsocket errors: "
                f"send {c['send_errors']}, receive {c['recv_errors']} · status datagrams "
                f"lost {c['stream_lost']}")

    def clients(self) -> int:
        """Browsers connected now (the loops draw only when there is one)."""
        return len(self.server.get_clients())

    def close(self, *, timeout: float = 0.5) -> None:
        """Stop the web server, waiting at most ``timeout`` s (idempotent).

        viser's stop waits until every connection of a browser has closed, and a browser
        keeps idle connections to a page it has left open for minutes (viser then gives
        up after 6 s). The server stops accepting at once; connections still open after
        ``timeout`` are dropped when the process exits.
        """
        if self._stop_thread is None:
            self._stop_thread = threading.Thread(target=self.server.stop, daemon=True,
                                                 name="dualarm-view-stop")
            self._stop_thread.start()
        self._stop_thread.join(timeout)

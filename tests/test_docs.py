"""The documentation builds: every page, every link inside the site, and the API reference
from the docstrings (mkdocs + mkdocstrings, warnings are errors); the lab guide's Python
client runs."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.support import ROOT

pytest.importorskip("mkdocs")
pytest.importorskip("mkdocstrings")


def test_docs_build_strict(tmp_path):
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file",
                        str(ROOT / "mkdocs.yml"), "--site-dir", str(tmp_path / "site")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    api = (tmp_path / "site" / "reference" / "api" / "index.html").read_text("utf-8")
    for name in ("DualArmSystem", "min_distance", "CollisionMonitor", "read_log", "Client"):
        assert name in api
    # the docstrings' Sphinx roles are shown as code, not as raw ":meth:" text
    import re

    raw = re.findall(r":(?:class|func|meth|data|mod|attr|exc):", api)
    assert not raw, f"{len(raw)} raw Sphinx roles on the API page"
    assert "<code>Arm.from_urdf</code>" in api


def test_the_lab_guides_python_client_runs_against_a_monitor(tmp_path):
    """The Python block of docs/guides/lab-setup.md, with this test's key file and monitor
    in its first assignment (and a long wait for each answer): it runs, and its last answer
    is a verdict of the monitor."""
    import re
    import threading
    import time

    from dualarm.geometry.presets import DEFAULT_PRESET, preset
    from dualarm.service import Client, generate_keys, write_keys
    from tests.support import server_in_thread

    text = (ROOT / "docs" / "guides" / "lab-setup.md").read_text("utf-8")
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    keys = generate_keys()
    key_file = write_keys(tmp_path / "keys", keys)
    with server_in_thread(preset(DEFAULT_PRESET).system, listen=("127.0.0.1", 0),
                          timeout=2.0, keys=keys, status_interval=None) as srv:
        stop = threading.Event()

        def right_arm():   # the other arm, so the monitor judges both
            with Client("right", srv.address, key=keys) as c:
                while not stop.is_set():
                    c.send_joint_state([0.0, -0.3, 0.0, 0.6, 0.0, -0.4, 0.0])
                    c.receive(0.0)
                    time.sleep(0.002)

        th = threading.Thread(target=right_arm, daemon=True)
        th.start()
        ours = f"key_file, server = {str(key_file)!r}, {tuple(srv.address)!r}"
        code = re.sub(r"^key_file, server = .*$", ours, code, count=1, flags=re.M)
        assert ours in code
        # a loaded test machine may answer later than a real controller's cycle: the same
        # code with a longer wait, so the test does not depend on timing
        assert "client.latest(timeout=0.005)" in code
        code = code.replace("client.latest(timeout=0.005)", "client.latest(timeout=10.0)")
        scope: dict = {}
        try:
            exec(compile(code, "lab-setup.md", "exec"), scope)
        finally:
            stop.set()
            th.join(10)
    cmd = scope["cmd"]
    assert cmd is not None and cmd.arm == "left" and cmd.state in ("safe", "detected")
    assert scope["stiffness"] == cmd.stiffness_left > 0

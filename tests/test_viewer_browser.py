"""The viewer in a real browser: Debian's Chromium driven by playwright-core
(tests/browser/viewer.test.mjs) against a real ``mrobot serve --no-worker``.

Needs ``apt-get install -y chromium`` and ``cd viewer && npm ci``; skipped without them.
``MROBOT_SCREENSHOTS=docs/screenshots`` also writes the README's screenshots.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from service.routers.viewer import VIEWER_DIR
from tests.test_jobs_helpers import REPO, free_port, start_server

pytestmark = pytest.mark.timeout(150)

CHROMIUM = Path(os.environ.get("CHROMIUM", "/usr/bin/chromium"))
PLAYWRIGHT = REPO / "viewer" / "node_modules" / "playwright-core"
SCRIPT = REPO / "tests" / "browser" / "viewer.test.mjs"


def _missing() -> str | None:
    if not CHROMIUM.exists():
        return f"{CHROMIUM} is missing: apt-get install -y chromium"
    if shutil.which("node") is None:
        return "node is missing (Node.js 20+)"
    if not PLAYWRIGHT.is_dir():
        return f"{PLAYWRIGHT} is missing: cd viewer && npm ci"
    return None


def test_viewer_in_chromium(tmp_path):
    """The page loads, draws a non-blank canvas, a slider changes the joint readout, a new
    obstacle forbids a sector named after it, a trajectory plays to its end, a batch is
    listed, and the console stays free of errors."""
    reason = _missing()
    if reason:
        pytest.skip(reason)
    # PYTHONPATH: serve this checkout's code whatever the venv's install points at
    server, url = start_server(
        tmp_path / "data",
        tmp_path,
        port=free_port(),
        args=("--no-worker",),
        PYTHONPATH=str(REPO),
    )
    env = {**os.environ, "MROBOT_URL": url, "CHROMIUM": str(CHROMIUM)}
    shots = os.environ.get("MROBOT_SCREENSHOTS")
    if shots:
        env["SCREENSHOT_DIR"] = str(Path(shots).resolve())
    try:
        done = subprocess.run(
            ["node", str(SCRIPT)],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        server.stop()
    report = f"{done.stdout}\n{done.stderr}\n--- server log ---\n{server.output()[-3000:]}"
    assert done.returncode == 0, report
    assert "ok - no console errors at the end" in done.stdout, report


def test_committed_assets_match_the_source(tmp_path):
    """``npm run build`` of viewer/ gives exactly the committed service/static/viewer."""
    if not (REPO / "viewer" / "node_modules" / "vite").is_dir() or shutil.which("node") is None:
        pytest.skip("viewer/node_modules is missing: cd viewer && npm ci")
    out = tmp_path / "viewer"
    done = subprocess.run(
        ["node", "node_modules/vite/bin/vite.js", "build", "--outDir", str(out), "--emptyOutDir"],
        cwd=REPO / "viewer",
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    built = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    shipped = {
        p.relative_to(VIEWER_DIR): p.read_bytes() for p in VIEWER_DIR.rglob("*") if p.is_file()
    }
    assert sorted(built) == sorted(shipped), "stale assets: cd viewer && npm run build"
    assert built == shipped, "stale assets: cd viewer && npm run build"

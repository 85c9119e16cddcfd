"""The README's screenshots of ``gcs_tools view`` during the reference flight.

Flies ``python -m autopilot --goto 15,20,30`` against ``python -m sitl
--speed 1`` with the viewer attached, opens the page in Debian's headless
Chromium and saves ``docs/view_climb.png`` (phase 1), ``docs/view_phase3.png``
and ``docs/view_arrival.png`` (phase 4, close to the target, camera following
the vehicle). Run: ``.venv/bin/python docs/view_screenshots.py``.
"""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mav6.link.ports import Ports  # noqa: E402

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
STATE = "document.getElementById('mav6-status').dataset"


def main() -> int:
    from playwright.sync_api import sync_playwright

    n = next(k for k in range(700, 900) if Ports(k).free())
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]

    def start(*args):
        return subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)

    procs = [start("autopilot", "-i", str(n), "--goto", "15,20,30")]
    procs.append(start("gcs_tools", "view", "-i", str(n), "--port", str(port)))
    procs[-1].stdout.readline()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1500, "height": 950})
            page.goto(f"http://127.0.0.1:{port}/")
            page.wait_for_selector("#mav6-status[data-t]", timeout=60_000)
            page.add_style_tag(content=".mantine-Notification-root{display:none !important}")  # "software WebGL"
            procs.append(start("sitl", "-i", str(n), "--speed", "1", "--duration", "60"))
            for cond, name in (("{s}.phase === '1' && +{s}.h > 12", "view_climb"),
                               ("{s}.phase === '3' && +{s}.y > 9", "view_phase3"),
                               ("{s}.phase === '4' && +{s}.x > 12", "view_arrival")):
                if name == "view_arrival":
                    page.get_by_label("camera follows the vehicle").check()
                page.wait_for_function(cond.format(s=STATE), timeout=120_000)
                if name != "view_climb":  # (phase 1 is short: no waiting for the charts' next refresh)
                    page.wait_for_timeout(1200)
                page.screenshot(path=str(ROOT / "docs" / f"{name}.png"))
                print(f"wrote docs/{name}.png")
            browser.close()
    finally:
        for proc in reversed(procs):
            proc.send_signal(2)
            proc.wait(timeout=10)
    return 0


if __name__ == "__main__":
    sys.exit(main())

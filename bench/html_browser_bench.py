"""Which browser driver the `bpc check --html` test uses: Playwright or the DevTools protocol by hand.

Both drive the system's headless Chromium (``/usr/bin/chromium``; nothing is downloaded) through the
same session: start the browser, open the page bpc wrote for rules/examples/hot_cold.bp, press ``j``
four times reading back what the page shows after each key, take a screenshot, stop.  Printed side by
side in one run: seconds per session (best and median of ``--repeats``), and the size each driver adds
to the environment.

* ``playwright``: ``playwright.sync_api`` with ``chromium.launch(executable_path=...)``.
* ``cdp``: websocket-client speaking the Chrome DevTools Protocol to ``--remote-debugging-port``
  (tests/browser_cdp.py, ~100 lines of our own).

    python -m bench.html_browser_bench [--repeats N]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = "/usr/bin/chromium"
PIP = {"playwright": "playwright==1.65.2", "websocket": "websocket-client==1.9.2 (bpc's `browser` extra)"}


def _size(module: str) -> str:
    spec = importlib.util.find_spec(module)
    if spec is None or not spec.submodule_search_locations:
        return "not installed"
    folder = Path(next(iter(spec.submodule_search_locations)))
    total = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())
    return f"{total / 2**20:.1f} MiB"


def with_playwright(page: Path, shot: Path) -> list[object]:
    from playwright.sync_api import sync_playwright

    seen: list[object] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        tab = browser.new_page(viewport={"width": 1400, "height": 900})
        tab.goto(page.as_uri())
        for _ in range(4):
            tab.keyboard.press("j")
            seen.append(tab.evaluate("bpcShown()"))
        tab.screenshot(path=str(shot))
        browser.close()
    return seen


def with_cdp(page: Path, shot: Path) -> list[object]:
    sys.path.insert(0, str(ROOT / "tests"))
    from browser_cdp import Browser

    seen: list[object] = []
    with Browser(CHROMIUM, width=1400, height=900) as b:
        b.open(page)
        for _ in range(4):
            b.key("j")
            seen.append(b.evaluate("bpcShown()"))
        b.screenshot(shot)
    return seen


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        page = Path(tmp) / "hot_cold.html"
        subprocess.run([sys.executable, "-m", "bpc", "check", str(ROOT / "rules/examples/hot_cold.bp"), "-q",
                        "--html", str(page)], check=False, capture_output=True)
        drivers: dict[str, Callable[[Path, Path], list[object]]] = {"playwright": with_playwright, "cdp": with_cdp}
        for name, package in (("playwright", "playwright"), ("cdp", "websocket")):
            if importlib.util.find_spec(package) is None:
                print(f"{name}: {package} is not installed (pip install {PIP[package]}); not measured")
                del drivers[name]
        times: dict[str, list[float]] = {k: [] for k in drivers}
        if not drivers:
            return 1
        results: dict[str, list[object]] = {}
        for _ in range(args.repeats):
            for name, run in drivers.items():        # interleaved, so drift on a noisy machine hits both
                t0 = time.perf_counter()
                results[name] = run(page, Path(tmp) / f"{name}.png")
                times[name].append(time.perf_counter() - t0)
    same = len({json.dumps(r) for r in results.values()}) == 1
    print(f"one session (start, open, 4 keys read back, screenshot, stop), {args.repeats} runs each; "
          f"the drivers saw the same page states: {same}")
    print(f"{'driver':<12}{'best s':>8}{'median s':>10}  package size")
    for name, package in (("playwright", "playwright"), ("cdp", "websocket")):
        if name not in times:
            continue
        ts = times[name]
        print(f"{name:<12}{min(ts):>8.2f}{statistics.median(ts):>10.2f}  {_size(package)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

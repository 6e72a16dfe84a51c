"""Screenshots of every screen of the person's page, at phone and laptop sizes.

Each sample of ``tests/web_samples.py`` (the same contexts the browser tests check)
is served by the samples' fake server, opened in Debian's Chromium and saved as
``docs/screenshots/<name>-<size>.png`` (``label-question-phone.png``…). The page is
shown as a person first sees it: focus on the robot's guess (or on STOP), no scanning;
two extra views show the step-scan highlight and the largest text (200%).

Run: ``python scripts/web_screenshots.py`` (needs playwright and /usr/bin/chromium).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from playwright.sync_api import Page, sync_playwright

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import web_samples as samples  # noqa: E402 - found through the path set just above

OUT = ROOT / "docs" / "screenshots"


#: Extra views: a screen as a person with another setting sees it (name → screen, settings).
EXTRA: dict[str, tuple[str, dict[str, object]]] = {
    "label-question-scanning": ("label-question", {"scan": "step"}),
    "label-question-largest-text": ("label-question", {"text_size": 200}),
}


def _shoot(page: Page, server: samples.FakeServer, name: str, out: Path) -> None:
    screen, person = EXTRA.get(name, (name, {}))
    server.state.person = {**samples.PERSON, **person}
    if screen in samples.SCREENS:
        server.state.show(samples.SCREENS[screen])
        page.goto(server.url)
    else:
        page.goto(server.url.replace(f"/s/{samples.SID}", f"/sample/{name}"))
    page.wait_for_selector("h1")
    page.wait_for_timeout(300)  # the stream's first screen, the announce region and focus settle
    page.screenshot(path=str(out), full_page=False)


def main(argv: list[str] | None = None) -> int:
    """Write every screenshot; print each file and its size."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT, help="folder for the PNGs")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    names = [*samples.SCREENS, *EXTRA, "settings", "researcher"]
    with samples.FakeServer(samples.SCREENS["label-question"]) as server, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=samples.CHROMIUM, args=samples.CHROMIUM_ARGS)
        for size, viewport in samples.SIZES.items():
            context = browser.new_context(viewport=viewport, reduced_motion="reduce")
            page = context.new_page()
            for name in names:
                out = args.out / f"{name}-{size}.png"
                _shoot(page, server, name, out)
                print(f"{out.relative_to(ROOT)}  {out.stat().st_size // 1024} KB")
            context.close()
        browser.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

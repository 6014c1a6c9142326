"""Open a leaderboard page in headless Chromium, check that it renders, and save a screenshot.

    python -m rlbench_leaderboard.check_page results/leaderboard/index.html

It checks the DOM Chromium built (a table per track, the cross-track table, the score bars)
and writes `screenshot.png` next to the page. Exit status 1 names what is missing.
"""

from __future__ import annotations

import re
import shutil
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

BROWSERS = ("chromium", "chromium-browser", "google-chrome")


def browser() -> str:
    for name in BROWSERS:
        if path := shutil.which(name):
            return path
    raise SystemExit("no Chromium found: apt-get install chromium")


def render(page: Path, screenshot: Path) -> str:
    """The DOM Chromium built from `page`; the screenshot goes to `screenshot`."""
    with tempfile.TemporaryDirectory(prefix="rlbench-chromium-") as profile:
        flags = [
            browser(),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            f"--user-data-dir={profile}",
            "--window-size=1200,1600",
        ]
        dom = subprocess.run(
            [*flags, "--dump-dom", page.resolve().as_uri()], capture_output=True, text=True, timeout=120, check=True
        ).stdout
        subprocess.run(
            [*flags, f"--screenshot={screenshot.resolve()}", page.resolve().as_uri()],
            capture_output=True,
            timeout=120,
            check=True,
        )
    return dom


def png_size(path: Path) -> tuple[int, int]:
    """Width and height from a PNG's IHDR chunk."""
    header = path.read_bytes()[:24]
    if header[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path} is not a PNG")
    return struct.unpack(">II", header[16:24])


def problems(dom: str, page_text: str) -> list[str]:
    """What the rendered page lacks, compared with the page's own sections."""
    found = []
    tracks = page_text.count('<section class="track">')
    if tracks == 0:
        found.append("the page has no track sections")
    if len(re.findall(r"<table>", dom)) < tracks + 2:
        found.append(f"the rendered DOM has fewer than {tracks + 2} tables (one per track, across tracks, every run)")
    if "Across tracks" not in dom:
        found.append("the cross-track table did not render")
    if page_text.count("<svg") and dom.count("<svg") < page_text.count("<svg"):
        found.append("score bars did not render")
    return found


def main(page: Path) -> int:
    screenshot = page.with_name("screenshot.png")
    missing = problems(render(page, screenshot), page.read_text())
    width, height = png_size(screenshot)
    if width < 600 or height < 400:
        missing.append(f"the screenshot is only {width}x{height}")
    for problem in missing:
        print(f"page check: {problem}", file=sys.stderr)
    if not missing:
        print(f"page check: {page} renders; screenshot {screenshot} ({width}x{height})")
    return 1 if missing else 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit(__doc__)
    sys.exit(main(Path(sys.argv[1])))

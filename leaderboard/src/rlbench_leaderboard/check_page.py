"""Open a leaderboard page in headless Chromium, check that it renders, and save a screenshot.

    python -m rlbench_leaderboard.check_page results/leaderboard/index.html

It checks the DOM Chromium built (a section and a table per track, the cross-track table, the
rank rule, every figure loaded: the page's own script writes how many images the browser
decoded into the DOM), that every figure the page links is an SVG file beside it, and writes
`screenshot.png` next to the page. Exit status 1 names what is missing.
"""

from __future__ import annotations

import html
import re
import shutil
import struct
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ElementTree
from pathlib import Path

from rlbench_leaderboard.statistics import RANK_RULE

BROWSERS = ("chromium", "chromium-browser", "google-chrome")
IMAGE = re.compile(r'<img src="([^"]+)"')
# Virtual time lets the page's load event (and its image count) happen before the DOM is dumped.
WAIT_MS = 10000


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
            f"--virtual-time-budget={WAIT_MS}",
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


def _is_svg(path: Path) -> bool:
    try:
        return ElementTree.parse(path).getroot().tag == "{http://www.w3.org/2000/svg}svg"
    except (OSError, ElementTree.ParseError):
        return False


def figure_problems(page: Path) -> list[str]:
    """Each figure the page links that is not an SVG file beside it."""
    links = [html.unescape(link) for link in IMAGE.findall(page.read_text())]
    return [f"figure {link} is missing or not an SVG" for link in links if not _is_svg(page.parent / link)]


def _body_number(dom: str, attribute: str) -> int | None:
    found = re.search(rf'<body[^>]*\s{attribute}="(\d+)"', dom)
    return int(found.group(1)) if found else None


def problems(dom: str, page_text: str) -> list[str]:
    """What the rendered page lacks, compared with the page's own sections."""
    found = []
    tracks = page_text.count('<section class="track"')
    if tracks == 0:
        found.append("the page has no track sections")
    if dom.count('<section class="track"') < tracks:
        found.append("a track section did not render")
    if len(re.findall(r"<table>", dom)) < tracks + 2:
        found.append(f"the rendered DOM has fewer than {tracks + 2} tables (one per track, across tracks, agents)")
    if "Across tracks" not in dom:
        found.append("the cross-track table did not render")
    if html.escape(RANK_RULE, quote=False) not in dom:  # how Chromium serialises a text node
        found.append("the rank rule is not stated")
    images = len(IMAGE.findall(page_text))
    loaded = _body_number(dom, "data-images-loaded")
    if images and loaded is None:
        found.append("the page's script did not report the figures it loaded")
    elif images and loaded != images:
        found.append(f"only {loaded} of {images} figures loaded")
    return found


def main(page: Path) -> int:
    screenshot = page.with_name("screenshot.png")
    missing = figure_problems(page) + problems(render(page, screenshot), page.read_text())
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

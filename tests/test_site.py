"""The study site (``make site``): built offline from the executed notebooks, then read in a real
browser (headless Chromium through Selenium): every page loads with no console error, no internal
link or image is broken, and the index and a notebook page show their figures.

The notebook pages come from the quick outputs that the notebook tests write to
``build/executed`` (this file runs after them in ``make test``); where there are none, one
notebook is run in quick mode first. The screenshots go to ``build/site-test/``.
"""

from __future__ import annotations

import functools
import http.server
import re
import shutil
import threading
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urljoin, urlparse

import numpy as np
import pytest

from studyutils.study import notebooks, paths, site

pytestmark = [pytest.mark.site, pytest.mark.slow]

SHOTS = paths.BUILD_DIR / "site-test"
CHROMIUM = [shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")]
DRIVER = shutil.which("chromedriver")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The site, built from the quick outputs into a temporary folder."""
    executed = paths.BUILD_DIR / "executed"
    figures = tmp_path_factory.mktemp("figures")
    if not any(executed.glob("*.ipynb")):
        notebooks.run_notebook(paths.NOTEBOOKS_DIR / "fig02_local_diffusion.py", quick=True, out_dir=executed,
                               figures_dir=figures)
    root = tmp_path_factory.mktemp("site")
    pages = site.build(out=root / "html", src=root / "src", executed_dirs=(("quick", executed),))
    return root / "html", pages


class _Refs(HTMLParser):
    """The hrefs, srcs and ids of one page."""

    def __init__(self):
        super().__init__()
        self.links, self.ids = [], set()

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.add(a["id"])
        for key in ("href", "src"):
            if a.get(key) and not (tag == "link" and a.get("rel") in ("preconnect", "dns-prefetch")):
                self.links.append(a[key])


def _refs(path: Path) -> _Refs:
    parser = _Refs()
    parser.feed(path.read_text(errors="replace"))
    return parser


def _pages(html: Path) -> list[Path]:
    return sorted(p for p in html.rglob("*.html") if not p.relative_to(html).parts[0].startswith("_"))


def test_site_has_every_page(built):
    html, pages = built
    assert (html / "index.html").is_file()
    assert [p.name for p in pages] == site.reading_order()
    for page in pages:
        assert (html / "notebooks" / f"{page.name}.html").is_file(), page.name
    for doc in (paths.ROOT / "docs").glob("*.md"):
        assert (html / "docs" / f"{doc.stem}.html").is_file(), doc.name
    assert (html / "claims.html").is_file() and (html / "api" / "index.html").is_file()
    assert any(p.mode == "quick" for p in pages), "no notebook page came from an executed run"


def test_no_broken_internal_link_and_no_network(built):
    html, _ = built
    ids = {}
    broken, external_assets = [], []
    for page in _pages(html) + sorted(html.glob("_*/**/*.html")):
        refs = _refs(page)
        ids[page.resolve()] = refs.ids
        for link in refs.links:
            url = urlparse(link)
            if url.scheme in ("http", "https") or link.startswith("//"):
                if re.search(r"\.(js|css)(\?|$)", url.path):
                    external_assets.append(f"{page.relative_to(html)} -> {link}")
                continue
            if url.scheme in ("mailto", "data", "javascript") or not url.path:
                continue
            target = (page.parent / unquote(url.path)).resolve()
            if not target.exists():
                broken.append(f"{page.relative_to(html)} -> {link}")
            elif url.fragment and target.suffix == ".html":
                if target not in ids:
                    ids[target] = _refs(target).ids
                if url.fragment not in ids[target]:
                    broken.append(f"{page.relative_to(html)} -> {link} (no such anchor)")
    assert not broken, "\n".join(broken[:20])
    assert not external_assets, "pages load scripts or styles from the network:\n" + "\n".join(external_assets[:20])


@pytest.fixture(scope="module")
def browser():
    chrome = next((c for c in CHROMIUM if c), None)
    if chrome is None or DRIVER is None:
        pytest.fail("headless Chromium and chromedriver are needed: run scripts/setup.sh --browser as root "
                    "(apt packages chromium, chromium-driver)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = chrome
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1400,1000",
                "--disable-extensions", "--no-first-run"):
        opts.add_argument(arg)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(DRIVER), options=opts)
    yield driver
    driver.quit()


@pytest.fixture(scope="module")
def served(built):
    """The site over HTTP on a local port, as a reader's browser sees it."""
    html, _ = built
    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    handler = functools.partial(Quiet, directory=str(html))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield html, f"http://127.0.0.1:{server.server_address[1]}/"
    server.shutdown()


def _images_loaded(driver) -> tuple[int, int]:
    """(images on the page, images that failed to load)."""
    return tuple(driver.execute_script(
        "const im = Array.from(document.images);"
        "return [im.length, im.filter(i => !(i.complete && i.naturalWidth > 0)).length];"))


def test_every_page_loads_in_chromium(served, browser):
    html, base = served
    problems = []
    for page in _pages(html):
        rel = page.relative_to(html).as_posix()
        browser.get(urljoin(base, rel))
        errors = [e["message"] for e in browser.get_log("browser") if e["level"] == "SEVERE"]
        if errors:
            problems.append(f"{rel}: {errors[:3]}")
        n, failed = _images_loaded(browser)
        if failed:
            problems.append(f"{rel}: {failed} of {n} images did not load")
    assert not problems, "\n".join(problems[:20])


def _shot(driver, url: str, name: str) -> tuple[np.ndarray, list]:
    """Open ``url``, scroll its first figure to the top, save a screenshot; (the screenshot, the
    figure's box on it in pixels [left, top, width, height], None if the page has no figure)."""
    import matplotlib.image as mpimg

    SHOTS.mkdir(parents=True, exist_ok=True)
    driver.get(url)
    box = driver.execute_script(
        "const i = document.querySelector('article img');"
        "if (!i || !(i.complete && i.naturalWidth > 0)) return null;"
        "i.scrollIntoView({behavior: 'instant', block: 'start'});"
        "const r = i.getBoundingClientRect(), s = window.devicePixelRatio;"
        "return [r.left * s, r.top * s, r.width * s, Math.min(r.height, window.innerHeight - r.top) * s];")
    path = SHOTS / f"{name}.png"
    driver.save_screenshot(str(path))
    return mpimg.imread(path), box


def test_screenshots_show_figures(served, browser):
    _, base = served
    for name, url in (("index", "index.html"), ("notebook_fig02_local_diffusion", "notebooks/fig02_local_diffusion.html")):
        img, box = _shot(browser, base + url, name)
        assert box is not None, f"{name}: the page has no loaded figure"
        left, top, width, height = (int(round(v)) for v in box)
        assert width > 200 and height > 100, f"{name}: the figure is not on screen ({box})"
        region = (img[top:top + height, left:left + width, :3] * 255).astype(np.uint8).reshape(-1, 3)
        colours = len(np.unique(region, axis=0))
        # a plot on screen: many distinct colours inside the figure's box, not a blank or broken image
        assert colours > 100 and region.std() > 10, f"{name}: the screenshot shows no figure ({colours} colours)"


def test_a_3d_scene_renders(served, browser):
    """An interactive scene (vtk.js in a frame) draws the seabed: WebGL works and the data loaded."""
    import time

    import matplotlib.image as mpimg

    html, base = served
    page = next((p for p in _pages(html) if p.parent.name == "notebooks" and "<iframe" in p.read_text()), None)
    assert page is not None, "no notebook page embeds a 3-D scene (no run exported one to build/executed/scenes)"
    browser.get(urljoin(base, page.relative_to(html).as_posix()))
    box = browser.execute_script(
        "const f = document.querySelector('article iframe'); f.loading = 'eager';"
        "f.scrollIntoView({behavior: 'instant', block: 'start'});"
        "const r = f.getBoundingClientRect(); return [r.left, r.top, r.width, Math.min(r.height, window.innerHeight - r.top)];")
    time.sleep(3)  # vtk.js decodes the inlined scene and draws it
    errors = [e["message"] for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    path = SHOTS / f"scene_{page.stem}.png"
    SHOTS.mkdir(parents=True, exist_ok=True)
    browser.save_screenshot(str(path))
    left, top, width, height = (int(round(v)) for v in box)
    region = (mpimg.imread(path)[top + 10:top + height - 10, left + 10:left + width - 10, :3] * 255).astype(np.uint8)
    colours = len(np.unique(region.reshape(-1, 3), axis=0))
    assert not errors, errors[:3]
    assert colours > 100, f"{page.name}: the scene drew nothing ({colours} colours in its frame)"

r"""Opens built pages of the manual in headless Chromium, as a reader's browser shows them,
and checks that they render: the page's title, its math typeset by MathJax (served from
the built site, no CDN) without errors, and every image loaded.

    python docs/check_pages.py docs/_build/html                 # the pages below
    python docs/check_pages.py docs/_build/html --screenshots S  # also a PNG of each page, into S

Each page is loaded in a frame of a small harness page; once MathJax has run, a script
reads the frame's document (typeset formulas, MathJax errors, each image's natural
width) and Chromium prints the result in the harness's DOM. Exit status 1 names what
failed.
"""
from __future__ import annotations

import argparse
import base64
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile

# page -> (what its title must contain, whether it must hold math, whether it must hold images)
PAGES = {
    "index.html": ("torch_unisoma", True, False),
    "api/nn.html": ("torch_unisoma.nn", True, False),
    "own_runs.html": ("Your own FE runs", False, False),
    "demo.html": ("main job", False, True),
    "benchmarks.html": ("Benchmark results", False, True),
}
# what the manifest page's generated key table must hold
MANIFEST_KEYS = ("length_scale", "target_frame", "translation", "displacement")

HARNESS = """<!doctype html><html><body>
<iframe id="page" src="{url}" width="1280" height="2000"></iframe>
<script>
const frame = document.getElementById("page");
frame.onload = () => setTimeout(() => {{
  const doc = frame.contentDocument;
  const result = {{
    title: doc.title,
    math: doc.querySelectorAll("mjx-container").length,
    math_errors: doc.querySelectorAll("mjx-merror").length,
    raw_math: doc.querySelectorAll(".math:not(:has(mjx-container))").length,
    // a display formula that scrolls up and down in its box (a bar beside it) reads badly
    math_scrolls: [...doc.querySelectorAll(".math-wrapper")].filter(w =>
      !["hidden", "visible"].includes(frame.contentWindow.getComputedStyle(w).overflowY)
      && w.scrollHeight > w.clientHeight + 1).length,
    images: [...doc.images].map(i => [i.getAttribute("src"), i.complete && i.naturalWidth > 0]),
    text: doc.body.innerText.slice(0, 200000),
  }};
  document.body.setAttribute("data-result", btoa(unescape(encodeURIComponent(JSON.stringify(result)))));
}}, 4000);
</script></body></html>"""


def browser() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    sys.exit("check_pages: no Chromium found (Debian: apt-get install chromium)")


def flags(profile: str) -> list[str]:
    # the flags that keep a headless Chromium from reaching for the network at start
    return ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--allow-file-access-from-files", f"--user-data-dir={profile}"]


def render(chromium: str, page: str, work: str) -> dict:
    harness = os.path.join(work, "harness.html")
    with open(harness, "w") as f:
        f.write(HARNESS.format(url="file://" + os.path.abspath(page)))
    done = subprocess.run([chromium, *flags(os.path.join(work, "profile")), "--virtual-time-budget=15000",
                           "--dump-dom", "file://" + harness], capture_output=True, text=True, timeout=120)
    found = re.search(r'data-result="([^"]+)"', done.stdout)
    if not found:
        raise RuntimeError(f"{page}: the harness read nothing (chromium said: {done.stderr[-500:]})")
    return json.loads(base64.b64decode(found.group(1)).decode("utf-8"))


def screenshot(chromium: str, page: str, work: str, path: str) -> None:
    subprocess.run([chromium, *flags(os.path.join(work, "profile")), "--virtual-time-budget=8000",
                    "--window-size=1280,1600", f"--screenshot={path}", "file://" + os.path.abspath(page)],
                   capture_output=True, timeout=120, check=True)


def check(site: str, screenshots: str | None = None) -> list[str]:
    chromium = browser()
    failures = []
    with tempfile.TemporaryDirectory() as work:
        for name, (title, math, images) in PAGES.items():
            page = os.path.join(site, name)
            if not os.path.isfile(page):
                failures.append(f"{name}: not built")
                continue
            result = render(chromium, page, work)
            said = (f"{name}: title {result['title']!r}, {result['math']} formulas typeset, "
                    f"{len(result['images'])} images")
            print(said)
            if title not in result["title"]:
                failures.append(f"{name}: title {result['title']!r} lacks {title!r}")
            if math and result["math"] == 0:
                failures.append(f"{name}: no formula was typeset (is MathJax served from the site?)")
            if result["math_errors"] or result["raw_math"]:
                failures.append(f"{name}: {result['math_errors']} MathJax errors, {result['raw_math']} formulas "
                                "left as TeX")
            if result["math_scrolls"]:
                failures.append(f"{name}: {result['math_scrolls']} display formulas scroll within their box")
            if images and not result["images"]:
                failures.append(f"{name}: no image")
            failures += [f"{name}: image {src} did not load" for src, ok in result["images"] if not ok]
            if name == "own_runs.html":
                failures += [f"{name}: the manifest reference lacks the key {key!r}"
                             for key in MANIFEST_KEYS if key not in result["text"]]
            if screenshots:
                os.makedirs(screenshots, exist_ok=True)
                screenshot(chromium, page, work, os.path.join(screenshots, name.replace("/", "_") + ".png"))
    return failures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("site", help="the built manual (docs/_build/html)")
    parser.add_argument("--screenshots", help="also write a PNG of each page into this folder")
    args = parser.parse_args()
    failures = check(args.site, args.screenshots)
    for failure in failures:
        print("FAILED:", failure)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())

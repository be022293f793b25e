"""Open every page of the built book in headless Chromium, served from 127.0.0.1, and fail on what a reader would
see as broken (run by ``make check-book`` and by .ci/run after the build):

- a request to anything but the local server (Chromium's net log of the page load, after its scripts ran);
- a page with math whose DOM has no rendered MathJax element (``mjx-container``);
- an ``<img>`` or internal link to a file that the build does not have;
- an output cell that is a bare return value (an int such as the byte count of ``Path.write_text``, ``True``, the
  ``Path`` that ``save_figure`` returns), a
  traceback or stderr;
- an image of the page's text (its ``<article>``) outside a ``<figure>`` with a ``<figcaption>`` (every figure of the
  book is numbered and captioned: the notebooks give each one a cell with ``mystnb.figure`` metadata);
- a number printed with more than :data:`MAX_DIGITS` significant digits in the text a reader sees (code inputs and
  math left out), such as a raw float repr;
- a table, printed block or Markdown output wider than the column it sits in (the reader would have to scroll it
  sideways, or would not see its right part), at a laptop's window (:data:`WINDOW`): the server appends
  :data:`LAYOUT_PROBE` to every page it serves, which measures the laid-out page and writes what overflows into
  the DOM that ``--dump-dom`` returns. Code inputs are left out. A failure (``--report-layout``: only reported below
  the page list, for a look at a page in progress).

Prints one line per page and exits 1 if any page fails. Needs ``chromium`` (Debian package) on the PATH.
"""

from __future__ import annotations

import argparse
import functools
import html
import html.parser
import http.server
import json
import re
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from urllib.parse import unquote, urlparse

ROOT = Path(__file__).resolve().parents[1]
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-default-apps", "--disable-extensions", "--virtual-time-budget=15000"]
WINDOW = (1300, 1800)
"""The window the pages are laid out in [px]: a laptop screen (the book's article column is about 800 px wide)."""
LAYOUT_PROBE = b"""<script>
window.addEventListener("load", () => setTimeout(() => {
  const art = document.querySelector("article") || document.body;
  const found = [];
  const seen = new Set();
  for (const el of art.querySelectorAll("table, pre, .output, .cell_output > div")) {
    if (el.closest(".cell_input") || seen.has(el)) continue;
    const box = el.parentElement && el.tagName === "TABLE" ? el.parentElement : el;
    if (box.scrollWidth > box.clientWidth + 2) {
      for (const inner of box.querySelectorAll("*")) seen.add(inner);
      found.push(el.tagName.toLowerCase() + " " + box.scrollWidth + " px in " + box.clientWidth + " px: " +
                 (el.textContent || "").trim().replace(/\\s+/g, " ").slice(0, 50));
    }
  }
  const probe = document.createElement("div");
  probe.id = "layout-probe";
  probe.dataset.overflow = JSON.stringify(found);
  document.body.appendChild(probe);
}, 200));
</script>"""
"""The script appended to each served page (before ``</body>``): every table, printed block or output box whose
content is wider than its box (the box scrolls or clips it), by tag, widths and its first words."""
STRICT_LAYOUT = "--report-layout" not in sys.argv[1:]
"""Whether a block wider than its column fails the page (the default); with ``--report-layout`` each is reported
below the page list instead."""
WIDE: dict[str, list[str]] = {}
"""The wide blocks per page of a check with ``--report-layout``."""
PROBE_RESULT = re.compile(r'<div id="layout-probe" data-overflow="([^"]*)"')
BARE_OUTPUT = re.compile(r'<div class="output text_plain[^"]*"><div class="highlight"><pre><span></span>'
                         r"\s*(-?\d+|True|False|None|(?:Posix|Windows)?Path\(.*?\))\s*</pre>")
TRACEBACK = re.compile(r"Traceback \(most recent call last\)|class=\"output (?:traceback|stderr)")
MAX_DIGITS = 6
LONG_NUMBER = re.compile(r"(?<![\w.])-?(\d+\.\d+)(?:[eE][-+]?\d+)?(?![\w.])")


class _ReaderText(html.parser.HTMLParser):
    """The text of an ``<article>`` that a reader sees as prose or output: without scripts, styles, code-cell inputs
    (``cell_input``), API signatures (``sig``), math (``math``, MathJax) and hidden elements."""

    SKIP_CLASSES = ("cell_input", "math", "MathJax", "highlight-python", "highlight-ipython3", "linenos",
                    "sig")  # "sig": an API signature on the code page (its defaults are code, as in the source)
    VOID = {"br", "img", "hr", "meta", "link", "input", "col", "area", "base", "embed", "source", "track", "wbr"}

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.stack: list[bool] = []
        self.parts: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag in self.VOID:
            return
        classes = (dict(attrs).get("class") or "").split()
        skip = (tag in ("script", "style", "code", "math") or any(c in self.SKIP_CLASSES for c in classes)
                or (self.stack and self.stack[-1]))
        self.stack.append(bool(skip))

    def handle_endtag(self, tag: str) -> None:
        if tag not in self.VOID and self.stack:
            self.stack.pop()

    def handle_data(self, data: str) -> None:
        if not (self.stack and self.stack[-1]):
            self.parts.append(data)


def article(source: str) -> str:
    """The page's ``<article>`` (its text, without the theme's navigation), or the whole page if it has none."""
    start = source.find("<article")
    end = source.rfind("</article>")
    return source[start:end] if 0 <= start < end else source


def uncaptioned_images(source: str) -> list[str]:
    """The ``src`` of every image of the page's article that is not inside a ``<figure>`` with a caption."""
    text = article(source)
    out = []
    for m in re.finditer(r'<img\b[^>]*?\ssrc="([^"]+)"', text):
        before = text[: m.start()]
        opened, closed = before.rfind("<figure"), before.rfind("</figure>")
        end = text.find("</figure>", m.end())
        if opened <= closed or end < 0 or "<figcaption" not in text[m.end():end]:
            out.append(m.group(1))
    return out


def long_numbers(source: str, max_digits: int = MAX_DIGITS) -> list[str]:
    """Numbers in the reader's text with more than ``max_digits`` significant digits (e.g. ``0.02217951043142432``)."""
    parser = _ReaderText()
    parser.feed(article(source))
    found = []
    for m in LONG_NUMBER.finditer(" ".join(parser.parts)):
        digits = m.group(1).replace(".", "").lstrip("0")
        if len(digits) > max_digits:
            found.append(m.group(0))
    return found


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args: object) -> None:  # noqa: D102 - no access log on the console
        pass

    def send_head(self) -> object:  # noqa: D102 - an HTML page gets the layout probe appended
        path = Path(self.translate_path(self.path))
        if path.is_dir():
            path = path / "index.html"
        if path.suffix != ".html" or not path.is_file():
            return super().send_head()
        import io

        body = path.read_bytes().replace(b"</body>", LAYOUT_PROBE + b"</body>", 1)
        self.send_response(200)
        self.send_header("Content-type", "text/html; charset=utf-8")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        return io.BytesIO(body)


class _QuietServer(http.server.ThreadingHTTPServer):
    def handle_error(self, request: object, client_address: object) -> None:  # a browser that closed early
        pass


def serve(directory: Path) -> tuple[http.server.ThreadingHTTPServer, int]:
    handler = functools.partial(_QuietHandler, directory=str(directory))
    server = _QuietServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, server.server_address[1]


def _page_requests(netlog: Path, origin: str) -> list[str]:
    """Every URL that the page itself requested: net-log events whose initiator is the page's origin (Chromium's
    own update, time and account checks have the initiator "not an origin" and are not the page's)."""
    text = netlog.read_text(errors="replace")
    try:
        log = json.loads(text)
    except ValueError:  # a log cut at exit: close it
        log = json.loads(text.rstrip().rstrip(",") + "]}")
    urls = {e["params"]["url"] for e in log.get("events", [])
            if e.get("params", {}).get("initiator") == origin and "url" in e.get("params", {})}
    return sorted(urls)


def load(chromium: str, url: str, workdir: Path) -> tuple[str, list[str]]:
    """The DOM after the page's scripts ran, and every URL that the page requested."""
    netlog = workdir / "net.json"
    profile = tempfile.mkdtemp(dir=workdir)
    out = subprocess.run([chromium, *FLAGS, f"--window-size={WINDOW[0]},{WINDOW[1]}", f"--user-data-dir={profile}",
                          f"--log-net-log={netlog}", "--dump-dom", url], capture_output=True, text=True, timeout=120)
    parsed = urlparse(url)
    urls = _page_requests(netlog, f"{parsed.scheme}://{parsed.netloc}") if netlog.is_file() else []
    netlog.unlink(missing_ok=True)
    shutil.rmtree(profile, ignore_errors=True)
    return out.stdout, urls


def check_page(page: Path, build: Path, dom: str, urls: list[str], port: int) -> list[str]:
    problems = []
    external = [u for u in urls if urlparse(u).scheme in ("http", "https", "ws", "wss")
                and urlparse(u).hostname not in ("127.0.0.1", "localhost")]
    if external:
        problems.append(f"requests outside: {external[:3]}")
    source = page.read_text(errors="replace")
    if ('class="math' in source or "\\(" in source) and "mjx-container" not in dom:
        problems.append("math not rendered (no mjx-container)")
    refs = [("src", r) for r in re.findall(r'<(?:img|script)\b[^>]*?\ssrc="([^"]+)"', source)]
    refs += [("href", r) for r in re.findall(r'<a\b[^>]*?\shref="([^"#][^"]*)"', source)]
    for attr, ref in refs:
        parsed = urlparse(html.unescape(ref))
        if parsed.scheme or ref.startswith("//") or ref.startswith("mailto:"):
            continue
        target = (page.parent / unquote(parsed.path)).resolve()
        if parsed.path and not target.exists():
            problems.append(f"broken {attr}: {ref}")
    bare = BARE_OUTPUT.findall(source)
    if bare:
        problems.append(f"bare output values {bare[:5]}")
    if TRACEBACK.search(source):
        problems.append("traceback or stderr in an output")
    images = uncaptioned_images(source)
    if images:
        problems.append(f"{len(images)} image(s) without a numbered caption: {images[:3]}")
    numbers = long_numbers(source)
    if numbers:
        problems.append(f"numbers with more than {MAX_DIGITS} significant digits: {numbers[:5]}")
    wide = overflowing(dom)
    if wide is None:
        problems.append("the layout probe did not run (no #layout-probe in the DOM)")
    elif wide and STRICT_LAYOUT:
        problems.append(f"{len(wide)} block(s) wider than their column at {WINDOW[0]} px: {wide[:3]}")
    elif wide:
        WIDE[page.name] = wide
    return problems


def overflowing(dom: str) -> list[str] | None:
    """What the layout probe (:data:`LAYOUT_PROBE`) found wider than its box in a page's DOM; None without it."""
    m = PROBE_RESULT.search(dom)
    return None if m is None else json.loads(html.unescape(m.group(1)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--build", type=Path, default=ROOT / "book" / "_build" / "html")
    ap.add_argument("--chromium", default=shutil.which("chromium") or shutil.which("chromium-browser"))
    ap.add_argument("--report-layout", action="store_true",
                    help="report blocks wider than their column instead of failing their page")
    args = ap.parse_args(argv)
    if not args.chromium:
        ap.error("chromium not found: apt-get install chromium (Debian) or pass --chromium PATH")
    generated = ("genindex.html", "search.html", "py-modindex.html")  # Sphinx's indexes
    pages = sorted(p for p in args.build.glob("*.html") if p.name not in generated)
    pages += sorted((args.build / "executed").glob("*.html")) if (args.build / "executed").is_dir() else []
    if not pages:
        ap.error(f"no pages in {args.build}; build the book first (make book)")
    server, port = serve(args.build)
    failed = 0
    with tempfile.TemporaryDirectory() as tmp:
        for page in pages:
            rel = page.relative_to(args.build).as_posix()
            dom, urls = load(args.chromium, f"http://127.0.0.1:{port}/{rel}", Path(tmp))
            problems = check_page(page, args.build, dom, urls, port)
            n_math = dom.count("<mjx-container")
            n_img = len(re.findall(r"<img ", dom))
            status = "FAIL " + "; ".join(problems) if problems else "ok"
            print(f"{rel}: {status} ({len(urls)} requests, {n_math} math, {n_img} images)")
            failed += bool(problems)
    server.shutdown()
    server.server_close()
    for name, wide in WIDE.items():
        print(f"{name}: {len(wide)} block(s) wider than their column at {WINDOW[0]} px (reported, "
              f"--report-layout): {wide[:3]}")
    print(json.dumps({"pages": len(pages), "failed": failed, "pages_with_wide_blocks": len(WIDE)}))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

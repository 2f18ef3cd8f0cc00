"""What the dashboard serves besides its API, read once at start: the page and its files
(dashboard/static/), and /docs, dashboard/README.md made one HTML page (`render_docs`)."""
from __future__ import annotations

import html
import posixpath
from pathlib import Path
from urllib.parse import urlsplit
from xml.etree.ElementTree import Element

import markdown
from markdown.treeprocessors import Treeprocessor

STATIC = Path(__file__).parent / "static"
DOCS = Path(__file__).parent / "README.md"
"""The dashboard's documentation, shipped with the package and served at /docs as HTML (`render_docs`)."""
TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
         ".css": "text/css; charset=utf-8", ".md": "text/plain; charset=utf-8", ".txt": "text/plain; charset=utf-8",
         ".png": "image/png", ".svg": "image/svg+xml", "": "text/plain; charset=utf-8"}


def load_static(root: Path = STATIC, docs: Path = DOCS) -> dict[str, tuple[bytes, str]]:
    """URL path -> (content, type) of every file under `root` ("/" is index.html) and of
    the documentation ("/docs")."""
    files = {}
    for path in sorted(root.rglob("*")):
        if path.is_file():
            url = "/static/" + path.relative_to(root).as_posix()
            files[url] = (path.read_bytes(), TYPES.get(path.suffix, "application/octet-stream"))
    if "/static/index.html" not in files:
        raise FileNotFoundError(f"{root / 'index.html'} is missing: is the package installed with its data?")
    files["/"] = files["/static/index.html"]
    if docs.is_file():
        files["/docs"] = (render_docs(docs, root), TYPES[".html"])
    return files


# === /docs ==============================================================================

DOCS_EXTENSIONS = ("tables", "fenced_code", "toc")
"""Python-Markdown's own extensions the README needs: its tables, its ```json blocks, and an
id on every heading, so that /docs#limits opens that section."""
DOCS_PAGE = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<link rel="stylesheet" href="/static/docs.css">
</head>
<body>
<nav><a href="/">the dashboard</a> · <a href="/api">/api</a> · <a href="/metrics">/metrics</a></nav>
<main>
{body}
</main>
</body>
</html>
"""


def static_url(src: str, docs_dir: Path, root: Path) -> str | None:
    """The URL under which the dashboard serves the image `src` of the documentation in
    `docs_dir` (a path relative to it that lands in the static folder `root`), else None."""
    if not src or urlsplit(src).scheme or src.startswith("/"):
        return None  # the page may load nothing from elsewhere (the server's SECURITY), and /-paths name no file
    target, root = (docs_dir / src).resolve(), root.resolve()
    if not (target.is_file() and target.is_relative_to(root)):
        return None
    return "/static/" + target.relative_to(root).as_posix()


class StaticImages(Treeprocessor):
    """Points each image of the documentation at the dashboard's copy of it; an image the
    dashboard does not serve (the screenshot lives in the repository's docs/, not in the
    package) becomes a note naming the file, instead of a broken image."""

    def __init__(self, md: markdown.Markdown, docs_dir: Path, root: Path) -> None:
        super().__init__(md)
        self.docs_dir, self.root = docs_dir, root

    def run(self, root: Element) -> None:
        for image in list(root.iter("img")):
            src = image.get("src", "")
            url = static_url(src, self.docs_dir, self.root)
            if url is not None:
                image.set("src", url)
                continue
            relative = bool(src) and not urlsplit(src).scheme and not src.startswith("/")
            where = (f"{posixpath.normpath(posixpath.join(self.docs_dir.name, src))} in the project's repository"
                     if relative else src)
            alt = image.get("alt") or "an image"
            image.attrib.clear()
            image.tag, image.text = "span", f"({alt}: {where}, not served here)"
            image.set("class", "not-served")


def render_docs(docs: Path, root: Path = STATIC) -> bytes:
    """The documentation `docs` (Markdown) as one HTML page, styled by static/docs.css.
    Python-Markdown with its defaults otherwise: the README is this project's own text."""
    md = markdown.Markdown(extensions=list(DOCS_EXTENSIONS), output_format="html")
    # After "inline" (20), which makes the <img> elements, before "prettify" (10).
    md.treeprocessors.register(StaticImages(md, docs.parent, root), "static-images", 15)
    text = docs.read_text(encoding="utf-8")
    first = text.lstrip().splitlines()[0] if text.strip() else ""
    title = first.removeprefix("# ") if first.startswith("# ") else "the dashboard's documentation"
    return DOCS_PAGE.format(title=html.escape(title), body=md.convert(text)).encode()

"""The dashboard works offline: every file it loads is served by the server itself."""

import re

from server.api.dashboard import STATIC

EXTERNAL = re.compile(
    r"""(?:src|href)\s*=\s*["'](?:https?:)?//|import\s.*["']https?://|url\(\s*["']?https?://"""
)


def test_no_file_loads_anything_from_another_host():
    files = sorted(p for p in STATIC.rglob("*") if p.suffix in {".html", ".js", ".css"})
    assert {p.name for p in files} >= {"index.html", "app.js", "style.css"}
    for path in files:
        text = path.read_text()
        assert not EXTERNAL.search(text), f"{path.name} loads from another host"


def test_every_module_the_page_imports_exists():
    for path in STATIC.glob("*.js"):
        for name in re.findall(r"""from\s+["']\./([\w.-]+)["']""", path.read_text()):
            assert (STATIC / name).is_file(), f"{path.name} imports missing {name}"

"""A small HTML reader for the report tests: images, links, tables and section headings."""

from html.parser import HTMLParser
from pathlib import Path


class ReportDoc(HTMLParser):
    """Collects ``imgs`` (src), ``links`` (src/href), ``h2`` texts and ``tables``:
    ``(class, rows, heading of the section it is in)``."""

    def __init__(self):
        super().__init__()
        self.imgs, self.links, self.tables, self.h2 = [], [], [], []
        self._table = self._row = self._cell = None
        self._cls = ""
        self._in_h2 = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for k in ("src", "href"):
            if k in a:
                self.links.append(a[k])
        if tag == "img":
            self.imgs.append(a.get("src", ""))
        elif tag == "h2":
            self._in_h2 = True
            self.h2.append("")
        elif tag == "table":
            self._table, self._cls = [], a.get("class", "")
        elif tag == "tr" and self._table is not None:
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = ""

    def handle_endtag(self, tag):
        if tag == "h2":
            self._in_h2 = False
        elif tag in ("td", "th") and self._cell is not None:
            self._row.append(self._cell)
            self._cell = None
        elif tag == "tr" and self._row is not None:
            self._table.append(self._row)
            self._row = None
        elif tag == "table" and self._table is not None:
            self.tables.append((self._cls, self._table, self.h2[-1] if self.h2 else ""))
            self._table = None

    def handle_data(self, data):
        if self._in_h2:
            self.h2[-1] += data
        if self._cell is not None:
            self._cell += data


def parse_report(path) -> ReportDoc:
    """Parse an HTML file."""
    d = ReportDoc()
    d.feed(Path(path).read_text(encoding="utf-8"))
    return d

"""A small reader of the HTML pages shadowqr writes (the sheet, the report), for the tests."""

from __future__ import annotations

import html.parser


class Page(html.parser.HTMLParser):
    """The text of elements by id, the image sources, the links and the check boxes of a page."""

    VOID = {"img", "input", "br", "meta", "link", "hr"}

    def __init__(self):
        super().__init__()
        self.text: dict[str, str] = {}
        self.images: list[str] = []
        self.links: list[str] = []
        self.checkboxes = 0
        self._stack: list[tuple[str, str | None]] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append(a.get("src", ""))
        elif "src" in a or "href" in a:
            self.links.append(a.get("src") or a.get("href"))
        if tag == "input" and a.get("type") == "checkbox":
            self.checkboxes += 1
        if "id" in a:
            self.text[a["id"]] = ""
        if tag not in self.VOID:
            self._stack.append((tag, a.get("id")))

    def handle_endtag(self, tag):
        while self._stack:
            if self._stack.pop()[0] == tag:
                break

    def handle_data(self, data):
        for _, key in self._stack:
            if key is not None:
                self.text[key] += data


def read_page(text: str) -> Page:
    """The :class:`Page` of HTML ``text``."""
    page = Page()
    page.feed(text)
    return page

"""The search summary's PDF read back with pypdf, an independent reader, beside the HTML
page's tables read with lxml, so that tests compare the two without the code that drew them."""

from __future__ import annotations

import io
import re

from lxml import html
from pypdf import PdfReader

SEGMENT_LINE = re.compile(r"[A-Z]+\d+ \d+ \d\.\d{3} \d\.\d{3} \d\.\d{3}")


def pdf_pages(body: bytes) -> tuple[PdfReader, list[str]]:
    """The reader (for its metadata) and each page's text."""
    assert body.startswith(b"%PDF-"), body[:20]
    reader = PdfReader(io.BytesIO(body), strict=True)
    return reader, [page.extract_text() for page in reader.pages]


def html_tables(page: str) -> tuple[dict[str, str], list[list[str]]]:
    """The HTML summary's facts {label: value} and its segment rows."""
    tree = html.fromstring(page)
    facts = {r.xpath("string(th)"): r.xpath("string(td)")
             for r in tree.xpath("//table[@class='summary']//tr")}
    segments = [[cell.text_content() for cell in row.xpath("td")]
                for row in tree.xpath("//table[@class='segments']//tr")[1:]]
    return facts, segments


def segment_lines(text: str) -> list[str]:
    """The segment table's rows as the PDF's text holds them, one line each."""
    return [line.strip() for line in text.splitlines() if SEGMENT_LINE.fullmatch(line.strip())]

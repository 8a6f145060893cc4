"""The report's sections (``(kind, body)`` pairs: ``h1``, ``h2``, ``p``, ``ul``, ``table``,
``figure``, ``video``) rendered as Markdown and as one self-contained HTML page (figures and
videos inlined)."""

from __future__ import annotations

import base64
import html
import os
import re
from pathlib import Path

from symoden_bench import store as store_


def table_md(headers, rows, marks=None) -> str:
    """A Markdown table; a cell marked ``best`` is bold; a ``|`` in a cell is escaped (``peak
    |u|`` stays one column)."""
    def esc(c):
        return str(c).replace("|", r"\|")
    lines = ["| " + " | ".join(map(esc, headers)) + " |", "|" + "---|" * len(headers)]
    for i, r in enumerate(rows):
        m = marks[i] if marks else [None] * len(r)
        lines.append("| " + " | ".join(f"**{esc(c)}**" if k == "best" else esc(c)
                                       for c, k in zip(r, m)) + " |")
    return "\n".join(lines)


def _table_html(headers, rows, marks=None) -> str:
    """An HTML table; ``marks`` (per cell: None, "best", "worse" or "bad") set each cell's class."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = []
    for i, r in enumerate(rows):
        m = marks[i] if marks else [None] * len(r)
        tds = "".join(f"<td{f' class={k}' if k else ''}>{html.escape(str(c))}</td>"
                      for c, k in zip(r, m))
        body.append(f"<tr>{tds}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def to_markdown(sections, out: Path) -> str:
    """The Markdown of ``sections``, its figures linked relative to ``out`` (the report's
    folder)."""
    md = []
    for kind, body in sections:
        if kind == "h1":
            md += [f"# {body}", ""]
        elif kind == "h2":
            md += [f"## {body}", ""]
        elif kind == "p":
            md += [body, ""]
        elif kind == "ul":
            md += [*[f"- {x}" for x in body], ""]
        elif kind == "table":
            md += [table_md(*body), ""]
        elif kind == "figure":
            caption, path = body
            md += [f"![{caption}]({os.path.relpath(path, out)})", "", f"*{caption}*", ""]
    return "\n".join(md)


def to_html(sections, store: Path) -> str:
    """One self-contained HTML page of ``sections``: figures and the videos of the store
    ``store`` inlined as data URLs (a video that is not a plain file of the store is left out,
    and said so)."""
    def img(p: Path) -> str:
        return "data:image/png;base64," + base64.b64encode(p.read_bytes()).decode()

    def video(rel: str) -> str:
        p = store / rel
        if not store_.own_file(store, p):
            return f"<p>{html.escape(rel)}: not a plain file of the store, left out</p>"
        kind = "video/mp4" if p.suffix == ".mp4" else "image/gif"
        data = "data:" + kind + ";base64," + base64.b64encode(p.read_bytes()).decode()
        if p.suffix == ".gif":
            return f'<img src="{data}" alt="{html.escape(rel)}">'
        return f'<video controls muted loop src="{data}" title="{html.escape(rel)}"></video>'

    body = []
    for kind, b in sections:
        if kind in ("h1", "h2"):
            body.append(f"<{kind}>{html.escape(b)}</{kind}>")
        elif kind == "p":
            text = re.sub(r"`([^`]*)`", r"<code>\1</code>", html.escape(b))
            body.append("<p>" + re.sub(r"\*([^*]+)\*", r"<i>\1</i>", text) + "</p>")
        elif kind == "ul":
            body.append("<ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in b) + "</ul>")
        elif kind == "table":
            body.append(_table_html(*b))
        elif kind == "figure":
            caption, path = b
            body.append(f'<figure><img src="{img(path)}" alt="{html.escape(caption)}">'
                        f"<figcaption>{html.escape(caption)}</figcaption></figure>")
        elif kind == "video":
            c, v = b
            body.append(f"<figure>{video(v)}<figcaption>{html.escape(c['scenario'])}: "
                        f"{html.escape(c['run'])}</figcaption></figure>")
    return ("<!doctype html><html lang=en><head><meta charset=utf-8>"
            "<title>symoden-bench report</title><style>"
            "body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em}"
            "table{border-collapse:collapse;font-size:13px;margin:1em 0}"
            "td,th{border:1px solid #ccc;padding:3px 6px;text-align:left}"
            "td.worse{background:#fde2e1}td.best{font-weight:bold;background:#e2f5e1}"
            "td.bad{background:#fff2cc}figure{margin:1em 0}img,video{max-width:100%}"
            "figcaption{font-size:13px;color:#444}</style></head><body>"
            + "".join(body) + "</body></html>")


def write_block(path: Path, marker: str, body: str) -> None:
    """Replace what lies between ``<!-- marker -->`` and ``<!-- /marker -->`` in the file ``path``
    with ``body`` (ValueError, one line, where the file has no such block)."""
    path = Path(path)
    old = path.read_text()
    new, n = re.subn(rf"(<!-- {re.escape(marker)} -->\n).*?(<!-- /{re.escape(marker)} -->)",
                     lambda m: m[1] + body + "\n" + m[2], old, flags=re.S)
    if n != 1:
        raise ValueError(f"{path}: no <!-- {marker} --> ... <!-- /{marker} --> block")
    path.write_text(new)

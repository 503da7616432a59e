"""The reproduction report: one static HTML page with its PNGs beside it (no rclpy, no network).

A report is a list of :class:`Section` s, one per dissertation table or figure reproduced; each
has rows of (item, the paper's number, FlexBot's number, a one-line verdict) and the figures
that go with it. :func:`write_report` writes ``index.html`` into the output folder, copying or
linking nothing from outside it (figure paths are relative to the folder, so the page reads
offline and moves with its folder); :func:`summary_text` gives the same tables for a terminal;
:func:`missing_links` lists the images and links of a written page that do not resolve (the
test's check, and the demo's last step). :func:`unfilled_rows` names rows with an empty cell.
"""
from __future__ import annotations

import datetime
import html
import os
import re
from dataclasses import dataclass, field


@dataclass
class Row:
    """One comparison: what is compared, the paper's value, FlexBot's measured value, verdict."""
    item: str
    paper: str
    flexbot: str
    verdict: str


@dataclass
class Section:
    """One dissertation table or figure: ``title`` (e.g. 'Table 3.1: ESC gain tuning, J1'),
    ``source`` (where in the dissertation), rows, figure paths relative to the report folder,
    free notes (where ours loses, why), the wall time of the step [s], and ``status`` ('ok', or
    'failed: reason' when the step could not run: the section then says so instead of numbers)."""
    title: str
    source: str = ''
    rows: list = field(default_factory=list)
    figures: list = field(default_factory=list)
    notes: str = ''
    wall_time: float = float('nan')
    status: str = 'ok'


_CSS = """
body { font-family: sans-serif; margin: 2em auto; max-width: 70em; color: #222; }
h1 { font-size: 1.6em; } h2 { font-size: 1.25em; margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.8em 0; }
th, td { border: 1px solid #bbb; padding: 0.3em 0.6em; text-align: left; vertical-align: top; }
th { background: #f0f0f0; }
td.verdict { font-style: italic; }
.failed { color: #a00; font-weight: bold; }
figure { display: inline-block; margin: 0.5em 1em 0.5em 0; }
figure img { max-width: 100%; border: 1px solid #ddd; }
.meta { color: #666; font-size: 0.9em; }
"""


def _e(text) -> str:
    return html.escape(str(text), quote=True)


def _check_relative(out_dir, rel):
    if os.path.isabs(rel) or rel.startswith('..'):
        raise ValueError(f'figure path {rel!r} must be relative to the report folder {out_dir} '
                         'and inside it (the page must move with its folder)')


def write_report(out_dir, sections, title='FlexBot: the dissertation reproduced', meta=None
                 ) -> str:
    """Write ``out_dir/index.html`` for ``sections``; returns its path. ``meta``: dict of
    run facts shown under the title (commit, machine, wall time, record path ...). Figure paths
    must be relative to out_dir (ValueError otherwise); a missing figure file is listed by
    :func:`missing_links`, not refused, so a failed step still gets its page."""
    os.makedirs(out_dir, exist_ok=True)
    meta = dict(meta or {})
    meta.setdefault('written', datetime.datetime.now().isoformat(timespec='seconds'))
    out = ['<!DOCTYPE html>', '<html lang="en"><head><meta charset="utf-8">',
           f'<title>{_e(title)}</title><style>{_CSS}</style></head><body>',
           f'<h1>{_e(title)}</h1>', '<p class="meta">'
           + '<br>'.join(f'{_e(k)}: {_e(v)}' for k, v in meta.items()) + '</p>']
    out.append('<h2 id="summary">Summary</h2><table><tr><th>step</th><th>dissertation</th>'
               '<th>status</th><th>wall time [s]</th></tr>')
    for i, s in enumerate(sections):
        status = s.status if s.status == 'ok' else f'<span class="failed">{_e(s.status)}</span>'
        wall = '' if s.wall_time != s.wall_time else f'{s.wall_time:.1f}'
        out.append(f'<tr><td><a href="#s{i}">{_e(s.title)}</a></td><td>{_e(s.source)}</td>'
                   f'<td>{status}</td><td>{wall}</td></tr>')
    out.append('</table>')
    for i, s in enumerate(sections):
        out.append(f'<h2 id="s{i}">{_e(s.title)}</h2>')
        if s.source:
            out.append(f'<p class="meta">{_e(s.source)}</p>')
        if s.status != 'ok':
            out.append(f'<p class="failed">{_e(s.status)}</p>')
        if s.rows:
            out.append('<table><tr><th></th><th>paper</th><th>FlexBot (measured)</th>'
                       '<th>verdict</th></tr>')
            for r in s.rows:
                out.append(f'<tr><td>{_e(r.item)}</td><td>{_e(r.paper)}</td>'
                           f'<td>{_e(r.flexbot)}</td><td class="verdict">{_e(r.verdict)}</td>'
                           '</tr>')
            out.append('</table>')
        if s.notes:
            out.append(f'<p>{_e(s.notes)}</p>')
        for fig in s.figures:
            _check_relative(out_dir, fig)
            out.append(f'<figure><a href="{_e(fig)}"><img src="{_e(fig)}" alt="{_e(fig)}">'
                       f'</a><figcaption>{_e(os.path.basename(fig))}</figcaption></figure>')
    out.append('</body></html>')
    path = os.path.join(out_dir, 'index.html')
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write('\n'.join(out) + '\n')
    return path


def missing_links(index_html) -> list:
    """Relative src/href targets of a written page that do not exist (anchors ignored)."""
    base = os.path.dirname(os.path.abspath(index_html))
    with open(index_html, encoding='utf-8') as fh:
        text = fh.read()
    missing = []
    for target in re.findall(r'(?:src|href)="([^"]+)"', text):
        target = html.unescape(target)
        if target.startswith('#') or re.match(r'^[a-z]+:', target):
            continue
        if not os.path.exists(os.path.join(base, target)):
            missing.append(target)
    return sorted(set(missing))


def unfilled_rows(sections) -> list:
    """'section / item' of every row with an empty cell (a report row must be measured)."""
    out = []
    for s in sections:
        for r in s.rows:
            if not all(str(c).strip() for c in (r.item, r.paper, r.flexbot, r.verdict)):
                out.append(f'{s.title} / {r.item}')
    return out


def summary_text(sections) -> str:
    """The sections' tables as plain text for the terminal."""
    lines = []
    for s in sections:
        head = f'== {s.title}' + (f'  [{s.source}]' if s.source else '')
        if s.status != 'ok':
            head += f'  ({s.status})'
        lines.append(head)
        if s.rows:
            w = [max(len(str(getattr(r, k))) for r in s.rows + [Row('', 'paper', 'FlexBot',
                                                                   'verdict')])
                 for k in ('item', 'paper', 'flexbot', 'verdict')]
            fmt = '  {:<%d}  {:<%d}  {:<%d}  {}' % tuple(w[:3])
            lines.append(fmt.format('', 'paper', 'FlexBot', 'verdict'))
            for r in s.rows:
                lines.append(fmt.format(r.item, r.paper, r.flexbot, r.verdict))
    return '\n'.join(lines)

"""The main job's code path, shortened (issue 15 item 6): `scripts/demo.py --quick` runs every
step through the nodes' actions and services on a composed stack, and writes a report whose
every table row is filled from measured values and whose links resolve; the page, opened in
headless Chromium (where it is installed: `./scripts/setup --browser`), shows every figure."""
import json
import os
import shutil
import subprocess
import sys

import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..'))


@pytest.fixture(scope='module')
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp('demo') / 'report'
    env = dict(os.environ)
    proc = subprocess.run([sys.executable, os.path.join(ROOT, 'scripts', 'demo.py'), '--quick',
                           '--skip', 'dob', '--out', str(out), '--domain', '80'],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    return out, proc


@pytest.mark.timeout(950)
def test_the_quick_pipeline_fills_every_row(report):
    from flexbot_tuning.report import Row, Section, missing_links, unfilled_rows
    out, proc = report
    assert (out / 'index.html').is_file(), proc.stdout[-3000:] + proc.stderr[-3000:]
    data = json.load(open(out / 'report.json', encoding='utf-8'))
    sections = [Section(**dict(s, rows=[Row(**r) for r in s['rows']])) for s in data['sections']]
    titles = [s.title for s in sections]
    failed = [(s.title, s.status) for s in sections if s.status != 'ok']
    assert not failed, (failed, proc.stdout[-3000:])
    assert len(sections) == 5, titles       # identify, gains, tune, shape, the record
    assert all(s.rows for s in sections[:4]), titles
    assert unfilled_rows(sections) == []
    assert missing_links(str(out / 'index.html')) == []
    with_figures = [s for s in sections if not s.title.startswith('Initial gains')]
    assert all(s.figures for s in with_figures), [(s.title, s.figures) for s in sections]
    assert (out / 'demo.mcap').stat().st_size > 0
    assert proc.returncode == 0, proc.stdout[-3000:]


def test_the_page_shows_every_figure_in_a_browser(report, tmp_path):
    browser = shutil.which('chromium') or shutil.which('chromium-browser')
    if browser is None:
        pytest.skip('headless Chromium is not installed (./scripts/setup --browser installs '
                    "Debian's chromium)")
    out, _ = report
    index = out / 'index.html'
    assert index.is_file()
    # the DOM after load: every <img> complete with a natural width (loaded), dumped by Chromium
    probe = tmp_path / 'probe.html'
    probe.write_text(index.read_text(encoding='utf-8').replace(
        '</body>', '<script>window.addEventListener("load", () => {'
        'const bad = [...document.images].filter(i => !(i.complete && i.naturalWidth > 0));'
        'document.title = "IMAGES " + document.images.length + " BROKEN " + bad.length;});'
        '</script></body>'), encoding='utf-8')
    for f in os.listdir(out):
        if not (tmp_path / f).exists():
            os.symlink(out / f, tmp_path / f)
    dom = subprocess.run([browser, '--headless', '--no-sandbox', '--disable-gpu',
                          '--virtual-time-budget=10000', '--dump-dom', probe.as_uri()],
                         capture_output=True, text=True, timeout=120)
    shot = tmp_path / 'shot.png'
    subprocess.run([browser, '--headless', '--no-sandbox', '--disable-gpu',
                    f'--screenshot={shot}', '--window-size=1400,4000', probe.as_uri()],
                   capture_output=True, timeout=120)
    assert 'BROKEN 0' in dom.stdout and 'IMAGES 0 ' not in dom.stdout, dom.stdout[:500]
    assert shot.is_file() and shot.stat().st_size > 10000

"""The reproduction report page (flexbot_tuning.report)."""
import os

import pytest

from flexbot_tuning.report import (Row, Section, missing_links, summary_text, unfilled_rows,
                                   write_report)


def _png(path):
    # a valid 1x1 PNG
    data = bytes.fromhex('89504e470d0a1a0a0000000d4948445200000001000000010806000000'
                         '1f15c4890000000d49444154789c6360000002000154a24f5d0000000049454e44ae426082')
    with open(path, 'wb') as fh:
        fh.write(data)


def test_page_links_resolve_and_rows_show(tmp_path):
    os.makedirs(tmp_path / 'figs')
    _png(tmp_path / 'figs' / 'a.png')
    sections = [Section('Table 3.1: J1', 'sec 3.7', [Row('final Kv', '0.3493', '0.31',
                                                         'same direction')],
                        figures=['figs/a.png'], notes='ours <b>loses</b> on Ki', wall_time=12.5),
                Section('Table 4.1', 'sec 4.4', status='failed: the stack did not start')]
    path = write_report(str(tmp_path), sections, meta={'commit': 'abc'})
    text = open(path, encoding='utf-8').read()
    assert missing_links(path) == []
    assert '0.3493' in text and '0.31' in text and 'same direction' in text
    assert '&lt;b&gt;loses&lt;/b&gt;' in text             # escaped, not markup
    assert 'failed: the stack did not start' in text and '12.5' in text
    assert 'Table 3.1: J1' in summary_text(sections)
    os.remove(tmp_path / 'figs' / 'a.png')
    assert missing_links(path) == ['figs/a.png']


def test_rows_must_be_filled_and_figures_inside_the_folder(tmp_path):
    s = [Section('x', rows=[Row('a', '1', '', 'v'), Row('b', '1', '2', 'v')])]
    assert unfilled_rows(s) == ['x / a']
    with pytest.raises(ValueError, match='relative'):
        write_report(str(tmp_path), [Section('y', figures=['/etc/passwd'])])
    with pytest.raises(ValueError, match='relative'):
        write_report(str(tmp_path), [Section('y', figures=['../z.png'])])

"""tools/readme_report.py: blocks between markers, and the benchmark JSON it consumes."""

import importlib.util
import json
from pathlib import Path

import pytest

PATH = Path(__file__).resolve().parent.parent / 'tools' / 'readme_report.py'


@pytest.fixture(scope='module')
def report():
    spec = importlib.util.spec_from_file_location('readme_report', PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_only_the_marked_block_changes(report):
    text = ('# title\nkept 1.0\n<!-- report:demo -->\nold 2.0\n<!-- /report:demo -->\n'
            '<!-- report:other -->\nother 3.0\n<!-- /report:other -->\n')
    updated = report.replace_block(text, 'demo', '| a |\n| 4.0 |')
    assert updated == text.replace('old 2.0', '| a |\n| 4.0 |')
    assert report.replace_block(updated, 'demo', '| a |\n| 4.0 |') == updated
    assert report.replace_block(text, 'missing', 'x') is None
    empty = '<!-- report:demo -->\n<!-- /report:demo -->'
    assert report.replace_block(empty, 'demo', 'new') == \
        '<!-- report:demo -->\nnew\n<!-- /report:demo -->'


def test_dynamic_control_table_from_the_bench_schema(report, tmp_path):
    path = tmp_path / 'bench.json'
    path.write_text(json.dumps({
        'executors': {
            'serial': {'cycle_median_us': 236.04, 'cycle_p99_us': 400.0,
                       'legs_median_us': 180.0, 'ratio_to_serial': 1.0},
            'pool': {'cycle_median_us': 1600.0, 'cycle_p99_us': 9000.0,
                     'legs_median_us': 1500.0, 'ratio_to_serial': 6.78}},
        'dispatch_us': 12.5}))
    table = report.dynamic_control_block(100, path)
    assert '| serial | 236.0 | 400.0 | 180.0 | 1.00 |' in table
    assert '| pool | 1600.0 | 9000.0 | 1500.0 | 6.78 |' in table
    assert 'Dispatch overhead: 12.5 us.' in table
    assert 'cores, load average' in table
    path.write_text(json.dumps({'executors': {'serial': {'cycle_median_us': 1.0}}}))
    with pytest.raises(report.Unavailable):
        report.dynamic_control_block(100, path)

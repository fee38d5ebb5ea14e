"""report.html: built from a small real offline run, self-contained, and rendered by Chromium."""

import base64
import json
from pathlib import Path
import re
import shutil
import subprocess
import tempfile

import numpy as np
import pytest

from xy_tune import cli, report_page

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / 'docs' / 'demo'
PNG_MAGIC = b'\x89PNG\r\n\x1a\n'
CHROMIUM = '/usr/bin/chromium'
WINDOW = (1280, 4000)
IMG_SRC = re.compile(r'<img [^>]*src="([^"]*)"')


@pytest.fixture(scope='module')
def run_dir(tmp_path_factory) -> Path:
    """Return the directory of a real 2-generation x 3-particle offline run, with its page."""
    out = tmp_path_factory.mktemp('page') / 'run'
    assert cli.main(['offline', '--generations', '2', '--particles', '3',
                     '--out', str(out)]) == 0
    report_page.write_report_page(out)
    return out


def _page(directory: Path) -> str:
    return (directory / report_page.REPORT_FILE).read_text(encoding='utf-8')


def test_page_is_self_contained(run_dir: Path) -> None:
    page = _page(run_dir)
    sources = IMG_SRC.findall(page)
    # Fig. 3, 4c, 4a, 4b from the run directory and the search-space grid.
    assert len(sources) == 5
    for source in sources:
        prefix = 'data:image/png;base64,'
        assert source.startswith(prefix)
        assert base64.b64decode(source[len(prefix):], validate=True).startswith(PNG_MAGIC)
    assert not re.search(r'(src|href)="(?!data:)', page)
    assert not re.search(r'https?://|<link|@import|url\(', page)


def test_page_summarises_the_run(run_dir: Path) -> None:
    page = _page(run_dir)
    result = json.loads((run_dir / 'result.json').read_text())
    evaluation = json.loads((run_dir / 'evaluation.json').read_text())
    summary = page[page.index('<table id="summary">'):]
    summary = summary[:summary.index('</table>')]
    assert '<th>after IPSO</th>' in summary
    assert '<td>460</td><td>' in summary  # KXpp before (Table 1's start)
    assert report_page._um(result['initial']['fitness_mm'], 4) in summary
    margin = result['best']['margins']['y']['position_loop']
    assert f'{margin["phase_margin_deg"]:.3g} deg' in summary
    for where in (evaluation['after'], evaluation['after']['table']):
        assert f'<td>{report_page._um(where["contour_error_max_mm"])}</td>' in summary
        assert f'<td>{report_page._um(where["follow_error_max_mm"]["y"])}</td>' in summary
    assert 'at the table (linear scale' in summary
    assert 'an offline run has no node graph' in page
    kept = result['best']['gains'] == result['initial']['gains']
    assert ('No candidate beat the initial gains' in page) == kept
    assert 'All 7 evaluated candidates were feasible (from evaluations.jsonl)' in page


def _small_result() -> dict:
    gains = {'x': {'kpp': 460.0, 'kvp': 0.03, 'kvi': 0.6},
             'y': {'kpp': 460.0, 'kvp': 0.04, 'kvi': 0.56}}
    return {'mode': 'online', 'algorithm': 'pso', 'outcome': 'canceled', 'evaluations': 3,
            'initial': {'gains': gains, 'fitness_mm': 6.2e-4},
            'best': {'gains': gains, 'fitness_mm': 6.2e-4},
            'history': [{'generation': 1, 'best_fitness_mm': 7e-4, 'particles': [
                {'gains': gains, 'fitness_mm': 7e-4, 'status': 'ok'},
                {'gains': gains, 'fitness_mm': None, 'status': 'infeasible'}]}],
            'warnings': ['x/axis_sim: lost 3 feedback blocks <late>'],
            'respawns': {'x/axis_sim': 1}}


def test_page_lists_infeasible_candidates_and_the_graphs_health(tmp_path: Path) -> None:
    result = _small_result()
    (tmp_path / 'result.json').write_text(json.dumps(result))
    lines = [{'evaluation': 3, 'generation': 1, 'particle': 1,
              'gains': result['initial']['gains'], 'status': 'infeasible',
              'fitness_mm': None, 'reason': 'y axis tripped: |e| > 2 mm & <limit>'},
             {'evaluation': 4, 'generation': 1, 'particle': 2,
              'gains': result['initial']['gains'], 'status': 'unsafe', 'fitness_mm': None,
              'reason': 'gain margin 1.2 dB < 3 dB'}]
    (tmp_path / 'evaluations.jsonl').write_text(
        ''.join(json.dumps(line) + '\n' for line in lines) + '{"evaluation": 5, "gen')
    page_path = report_page.write_report_page(tmp_path, tmp_path / 'html')
    assert page_path == tmp_path / 'html' / 'report.html'
    page = page_path.read_text(encoding='utf-8')
    table = page[page.index('<table id="infeasible">'):]
    table = table[:table.index('</table>')]
    assert table.count('<tr>') == 3  # heading + both (the cut-off last line skipped)
    assert '<td class="reason">y axis tripped: |e| &gt; 2 mm &amp; &lt;limit&gt;</td>' in table
    assert '<td>unsafe</td>' in table and 'gain margin 1.2 dB' in table
    assert '2 of 2 evaluated candidates were not feasible' in page
    assert '<li>x/axis_sim: lost 3 feedback blocks &lt;late&gt;</li>' in page
    assert 'node processes respawned</td><td>1 (x/axis_sim: 1)' in page
    assert '<th>best so far (PSO run canceled)</th>' in page
    # No figure files and no evaluation circle: Fig. 3 is drawn from result.json.
    assert len(IMG_SRC.findall(page)) == 2
    assert 'Not in the run directory: fig4c_contour_error_polar.png' in page
    assert 'evaluation.json is missing' in page


def test_a_page_without_figures_draws_nothing_and_says_how_to_draw_them(tmp_path: Path) -> None:
    # xy_tune --no-figures: only the PNGs there are (none here), no Fig. 3 from the history and
    # no search space (matplotlib is not even imported).
    (tmp_path / 'result.json').write_text(json.dumps(_small_result()))
    page = report_page.write_report_page(tmp_path, figures=False).read_text(encoding='utf-8')
    assert IMG_SRC.findall(page) == []
    assert 'Not in the run directory: fig3_best_fitness.png' in page
    assert 'Not drawn: the run had --no-figures; <code>xy_tune report DIR</code> draws it.' \
        in page
    assert '2 evaluated candidates' in page  # the tables are all there


def test_page_from_history_when_there_is_no_evaluations_file(tmp_path: Path) -> None:
    (tmp_path / 'result.json').write_text(json.dumps(_small_result()))
    page = report_page.write_report_page(tmp_path).read_text(encoding='utf-8')
    assert '1 of 2 evaluated candidates were not feasible (from result.json history)' in page
    assert 'not recorded in result.json history' in page


def test_demo_page_has_every_part(tmp_path: Path) -> None:
    committed = (DEMO / 'report.html').read_bytes()
    page_path = report_page.write_report_page(DEMO, tmp_path)
    assert page_path == tmp_path / 'report.html'
    assert (DEMO / 'report.html').read_bytes() == committed  # written to out_dir only
    page = page_path.read_text(encoding='utf-8')
    assert len(IMG_SRC.findall(page)) == 5
    assert 'All 301 evaluated candidates were feasible (from evaluations.jsonl)' in page
    assert '<td>0.6159</td><td>0.3350</td>' in page  # fitness before / after [µm]
    assert '<td>3.98</td><td>2.14</td>' in page  # max contour error at the feedback [µm]
    assert 'No candidate beat the initial gains' not in page


def test_page_needs_a_result_or_an_evaluation(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match='neither result.json nor evaluation.json'):
        report_page.write_report_page(tmp_path)
    with pytest.raises(FileNotFoundError, match='is not a directory'):
        report_page.write_report_page(tmp_path / 'absent')


def test_page_of_a_bag_report_takes_the_rebuilt_result(tmp_path: Path) -> None:
    gains = _small_result()['initial']['gains']
    result = {'mode': 'bag', 'algorithm': None, 'history': [], 'initial': {'gains': gains},
              'best': {'gains': gains}}
    evaluations = [{'evaluation': 1, 'generation': 0, 'particle': 0, 'gains': gains,
                    'status': 'failed', 'fitness_mm': None, 'reason': 'no result in 3 tries'}]
    page = report_page.write_report_page(tmp_path, result=result,
                                         evaluations=evaluations).read_text()
    assert '<td class="reason">no result in 3 tries</td>' in page
    assert '<th>after TUNING</th>' in page


def _chromium(*args: str) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [CHROMIUM, '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic',
             '--no-first-run', '--disable-background-networking', '--disable-component-update',
             '--disable-sync', f'--user-data-dir={profile}', *args],
            capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)


def test_page_renders_in_chromium(run_dir: Path, tmp_path: Path) -> None:
    if not Path(CHROMIUM).is_file() or shutil.which(CHROMIUM) is None:
        pytest.skip(f'no browser: {CHROMIUM} is not installed (apt-get install chromium)')
    from PIL import Image

    url = (run_dir / report_page.REPORT_FILE).as_uri()
    shot = tmp_path / 'shot.png'
    done = _chromium(f'--screenshot={shot}', f'--window-size={WINDOW[0]},{WINDOW[1]}', url)
    assert done.returncode == 0 and shot.is_file(), done.stderr[-2000:]
    with Image.open(shot) as image:
        assert image.size == WINDOW
        pixels = np.asarray(image.convert('L'), dtype=float)
    # Not blank: a good part is drawn, in more than a few shades.
    assert np.mean(pixels < 200) > 0.02
    assert np.unique(pixels).size > 50
    dom = _chromium('--virtual-time-budget=10000', '--dump-dom', url)
    assert dom.returncode == 0, dom.stderr[-2000:]
    body = re.search(r'<body data-images-total="(\d+)" data-images-loaded="(\d+)">', dom.stdout)
    assert body is not None, dom.stdout[:2000]
    total, loaded = (int(n) for n in body.groups())
    assert total == len(IMG_SRC.findall(_page(run_dir))) == 5
    assert loaded == total
    assert f'[{total}/{total} images loaded]</title>' in dom.stdout

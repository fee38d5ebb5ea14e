"""The README stays true: its node reference is what the nodes declare, its commands exist."""

import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _node_reference():
    spec = importlib.util.spec_from_file_location('node_reference',
                                                  ROOT / 'scripts' / 'node_reference.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_readme_node_reference_matches_the_live_nodes():
    reference = _node_reference()
    readme = (ROOT / 'README.md').read_text()
    assert reference.readme_block(readme) == reference.generate(), \
        'README is stale: run `python scripts/node_reference.py --write`'


def test_readme_commands_are_make_targets_and_ci_runs_the_test_command():
    readme = (ROOT / 'README.md').read_text()
    makefile = (ROOT / 'Makefile').read_text()
    for target in re.findall(r'^make (\w+)', readme, flags=re.MULTILINE):
        assert re.search(rf'^{target}:', makefile, flags=re.MULTILINE), target
    assert 'make test' in (ROOT / '.ci' / 'run').read_text()

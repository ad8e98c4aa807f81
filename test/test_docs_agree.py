"""What the README and the nodes' messages point a user to exists in the repository."""

import re
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
NODES = sorted(p.stem for pkg in ('afm_stage_sim', 'afm_controllers', 'afm_msgs_py')
               for p in (REPO / pkg / 'nodes').glob('*.py') if not p.stem.startswith('_'))
ROWS = [m.groups() for m in re.finditer(r'^\| `(config/[\w.]+\.yaml)` \| (.*) \|$',
                                        (REPO / 'README.md').read_text(), re.MULTILINE)]


def test_the_readme_lists_the_config_files():
    assert len(ROWS) >= 8 and all((REPO / path).is_file() for path, _ in ROWS)


@pytest.mark.parametrize('path, what', ROWS, ids=[path for path, _ in ROWS])
def test_every_node_the_readme_says_a_config_file_configures_has_its_section(path, what):
    # A node named before any parenthesis is one the file has a section for.
    named = [n for n in re.findall(r'`(\w+)`', what.split('(')[0]) if n in NODES]
    sections = set(yaml.safe_load((REPO / path).read_text()))
    assert set(named) <= sections, f'{path} has no section for {set(named) - sections}'


def test_the_bags_the_replay_node_suggests_exist():
    text = (REPO / 'afm_msgs_py' / 'nodes' / 'replay.py').read_text()
    suggested = set(re.findall(r'bags/\w+', text))
    assert suggested and all((REPO / bag / 'metadata.yaml').is_file() for bag in suggested), \
        suggested

"""The documentation names every topic, flag and parameter the code has."""
from pathlib import Path

from starshade_msgs_py.topics import ALL_TOPICS
from starshade_sim.run.orchestrator import build_parser
from starshade_sim.run.paramdoc import markdown

ROOT = Path(__file__).resolve().parents[2]


def test_readme_topic_table_lists_every_topic_with_its_type():
    readme = (ROOT / 'README.md').read_text()
    for t in ALL_TOPICS:
        assert f'| `{t.name}` | {t.type} |' in readme, t.name


def test_readme_lists_every_run_formation_flag():
    readme = (ROOT / 'README.md').read_text()
    for action in build_parser()._actions:
        for flag in action.option_strings:
            if flag.startswith('--') and flag != '--help':
                assert f'`{flag}' in readme, flag


def test_parameter_reference_is_current():
    assert (ROOT / 'docs' / 'parameters.md').read_text() == markdown(), \
        'docs/parameters.md is stale: python scripts/list_params.py > docs/parameters.md'

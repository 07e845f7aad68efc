"""The README's Python example runs as printed, and the docs name every command-line verb."""

import re
from pathlib import Path

import pytest

from surgvision.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]


def _verbs(parser, prefix=()):
    """Every runnable verb of the parser, as tuples of words."""
    subs = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"]
    if not subs:
        return [prefix]
    return [v for name, p in subs[0].choices.items() for v in _verbs(p, prefix + (name,))]


def test_the_readme_python_example_runs(tmp_path, monkeypatch, capsys):
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert blocks, "the README has no Python example"
    monkeypatch.chdir(tmp_path)
    exec(compile(blocks[0], "README.md", "exec"), {})
    out = capsys.readouterr().out.splitlines()
    # the simulated M1 capture maps every one of its 18 instruments after 15 views
    assert out[0] == "18 instruments placed from 15 views"
    x, y = (float(v) for v in re.search(r"tool centre \[\s*(\S+)\s+(\S+)\]", out[1]).groups())
    assert abs(x - 190) <= 8 and abs(y - 150) <= 8  # within one FHOG cell of the drawn centre


@pytest.mark.parametrize("verb", _verbs(build_parser()), ids=" ".join)
def test_docs_cli_has_a_section_per_verb(verb):
    text = (ROOT / "docs" / "cli.md").read_text()
    assert f"### surgvision {' '.join(verb)}\n" in text

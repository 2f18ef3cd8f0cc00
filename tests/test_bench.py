"""`tat bench --only SECTION` replaces one section of docs/benchmarks.md, keeps the rest."""
from __future__ import annotations

from tat.bench.main import replace_sections

OLD = """# Benchmarks

Written once.

## Simulator (issue: TAT simulator in C)

old simulator figures

## Self-play search (issue: ...)

old search figures
"""


def test_only_the_named_section_is_replaced_in_place():
    body = replace_sections(OLD, {"## Self-play search": "## Self-play search (issue: ...)\n\nnew search figures\n"})
    assert body.startswith("## Simulator") and "old simulator figures" in body
    assert "new search figures" in body and "old search figures" not in body
    assert body.index("## Simulator") < body.index("## Self-play search")
    assert "# Benchmarks" not in body  # the caller writes a fresh header


def test_missing_sections_are_appended_and_a_fresh_file_has_all():
    body = replace_sections("# Benchmarks\n\n## Simulator\n\nsim\n", {"## Other": "## Other\n\nx\n"})
    assert body == "## Simulator\n\nsim\n\n## Other\n\nx\n"
    assert replace_sections("", {"## A": "## A\n", "## B": "## B\n"}) == "## A\n\n## B\n"

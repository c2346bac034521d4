"""The README quotes the tables scripts/reproduce_paper.py wrote, not hand-typed numbers."""

import pytest
from conftest import REPO as ROOT

RESULTS = ROOT / "docs" / "results"


def test_readme_results_block_is_the_generated_tables():
    if not (RESULTS / "gaps.md").exists():
        pytest.skip("no results generated yet")
    readme = (ROOT / "README.md").read_text()
    start, end = readme.index("<!-- reproduce_paper:start -->"), readme.index("<!-- reproduce_paper:end -->")
    block = readme[start:end]
    for table in ("table2.md", "gaps.md"):
        assert (RESULTS / table).read_text().strip() in block, f"README's results block is not {table}"
    page = (RESULTS / "README.md").read_text()
    for table in ("table1.md", "table2.md", "bar.md", "gaps.md"):
        assert (RESULTS / table).read_text().strip() in page, f"the results page does not show {table}"
    assert "docs/results/README.md" in readme  # linked from the front door
    for line in page.splitlines():  # every figure the page shows is in the repository
        if line.startswith("!["):
            assert (RESULTS / line.split("(", 1)[1].rstrip(")")).is_file(), line

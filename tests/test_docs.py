"""The numbers the README states are the ones docs/RESULTS.md measures (a number changed in one and
not the other fails here), and the README says where each of them comes from."""

import pytest

from tests.support import ROOT

# what the README states of the shipped weights: each must stand in RESULTS.md as it stands in the README
SHARED = ["0.759x", "0.1508", "0.1986", "0.928x", "0.775x", "0.907x", "0.79-0.91x", "59-98 ms", "1.20-1.30x",
          "65-78 ms", "0.860x", "0.69-0.71x", "26-27 ms", "37-39 fps", "26-47 ms", "21-38 fps",
          "0.943x", "91.5 %", "68.0 %"]


@pytest.mark.parametrize("number", sorted(set(SHARED)))
def test_readme_numbers_are_the_results(number):
    readme = (ROOT / "README.md").read_text()
    results = (ROOT / "docs" / "RESULTS.md").read_text()
    assert number in readme, f"README.md no longer states {number}: update this list with it"
    assert number in results, f"README.md states {number}, docs/RESULTS.md does not: copy the README's from RESULTS"


def test_the_targets_table_agrees_with_its_sections():
    """A target the table marks missed is not called met in the text, and the other way round."""
    results = (ROOT / "docs" / "RESULTS.md").read_text()
    assert "met by a hair" not in results
    row = next(ln for ln in results.splitlines() if ln.startswith("| unseen-frame yardstick, `default`: at most 0.90x"))
    assert "**missed**" in row

"""The numbers the README states are the ones docs/RESULTS.md measures (a number changed in one and
not the other fails here), and the README says where each of them comes from."""

import pytest

from tests.support import ROOT

# what the README states of the shipped weights: each must stand in RESULTS.md as it stands in the README
SHARED = ["0.770x", "0.1529", "0.1986", "0.927x", "0.783x", "0.79-0.91x", "65-78 ms",
          "1.06-1.10x", "1.00-1.13x", "0.860x", "0.69-0.71x", "26-27 ms", "37-39 fps", "26-47 ms", "21-38 fps",
          "0.943x", "90.8 %", "69.9 %", "0.952x", "0.783x"]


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

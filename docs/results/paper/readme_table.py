"""Print the reference table of the README and of the docs' home page (between their
`<!-- reference-table -->` markers) from the committed paper store (this script's folder), or
write it into both with ``--write``:

    python docs/results/paper/readme_table.py [--write]

tests/test_stores.py fails while either page's table differs from this one."""

import sys
from pathlib import Path

from symoden_bench import markup, report, sweep

STORE = Path(__file__).resolve().parent        # docs/results/paper
ROOT = STORE.parents[2]                         # the repository
PAGES = (ROOT / "README.md", ROOT / "docs" / "index.md")


def table() -> str:
    return report.reference_table(STORE, sweep.load("paper", ["sweep.seeds=[0]"]))


if __name__ == "__main__":
    text = table()
    if "--write" in sys.argv:
        for page in PAGES:
            markup.write_block(page, "reference-table", text)
    print(text)

"""Print the README's reference table (between its `<!-- reference-table -->` markers) from the
committed paper store (this script's folder), or write it into README.md with ``--write``:

    python docs/results/paper/readme_table.py [--write]

tests/test_stores.py fails while the README's table differs from this one."""

import re
import sys
from pathlib import Path

from symoden_bench import report, sweep

STORE = Path(__file__).resolve().parent        # docs/results/paper
ROOT = STORE.parents[2]                         # the repository


def table() -> str:
    return report.reference_table(STORE, sweep.load("paper", ["sweep.seeds=[0]"]))


if __name__ == "__main__":
    text = table()
    if "--write" in sys.argv:
        readme = ROOT / "README.md"
        old = readme.read_text()
        new, n = re.subn(r"(<!-- reference-table -->\n).*?(<!-- /reference-table -->)",
                         lambda m: m[1] + text + "\n" + m[2], old, flags=re.S)
        if n != 1:
            sys.exit("README.md: no <!-- reference-table --> ... <!-- /reference-table --> block")
        readme.write_text(new)
    print(text)

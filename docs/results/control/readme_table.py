"""Print the control table (the nominal scenarios, held by each family's best controller) from
the committed control store (this script's folder), or write it with ``--write`` between the
`<!-- control-table -->` markers of the README, the docs' home page and docs/control.md, with the
home page's picture: the last frame of the store's cartpole swing-up video (every cell's attempt
from initial state 0, one tile each); and the robustness table (the same over the robustness
variants) between docs/control.md's `<!-- robustness-table -->` markers.

    python docs/results/control/readme_table.py [--write]

tests/test_stores.py fails while a page's table differs from this one."""

import sys
from pathlib import Path

import imageio.v3 as iio

from symoden_bench import markup
from symoden_bench.closedloop import page

STORE = Path(__file__).resolve().parent        # docs/results/control
ROOT = STORE.parents[2]                         # the repository
PAGES = (ROOT / "README.md", ROOT / "docs" / "index.md", ROOT / "docs" / "control.md")
HEADLINE = "cartpole-swingup"
PICTURE = ROOT / "docs" / "img" / f"control-{HEADLINE}-last-frame.png"


def last_frame(video: Path):
    frame = None
    for frame in iio.imiter(video):
        pass
    if frame is None:
        sys.exit(f"{video}: no frames")
    return frame


if __name__ == "__main__":
    text = page.headline_table(STORE)
    if "--write" in sys.argv:
        for p in PAGES:
            markup.write_block(p, "control-table", text)
        iio.imwrite(PICTURE, last_frame(STORE / "report" / f"video-{HEADLINE}.mp4"))
        markup.write_block(PAGES[-1], "robustness-table", page.headline_table(STORE, True))
    print(text)

"""Where the ISO-NE prices shipped with the project live, relative to the repository.

`python -m common.ev_world.trim_prices` writes the file there, pyproject's package data ships it,
`common.ev_world.prices.packaged_price_dir` finds it and deploy/compose.py mounts it into the grid's and
every EV's container. The standard library only: deploy/compose.py reads this module by its path.
"""

from pathlib import Path

PACKAGED_FOLDER = Path("common") / "ev_world" / "data" / "isone"  # the trimmed EIA file
# The folder that holds the `common` package this module was loaded from (a checkout, or site-packages).
LOADED_TREE = Path(__file__).resolve().parents[2]

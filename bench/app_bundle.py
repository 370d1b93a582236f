"""What a launch's `flwr run` spends on building its app bundle: Flower's build of the checkout against its
build of the staged app folder (fedv2g.app_bundle), measured here in one run, with the FAB bytes compared.

    python -m bench.app_bundle [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flwr.cli.build import build_fab_from_disk  # noqa: E402

from fedv2g.app_bundle import stage_app  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.app_bundle", description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args(argv)
    checkout, staged = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):
            t = time.perf_counter()
            whole = build_fab_from_disk(ROOT)
            checkout.append(time.perf_counter() - t)
            t = time.perf_counter()
            app = stage_app(ROOT, Path(tmp) / "app")
            fab = build_fab_from_disk(app)
            staged.append(time.perf_counter() - t)
            assert fab == whole, "the staged app's FAB differs from the checkout's"
    a, b = statistics.median(checkout), statistics.median(staged)
    print(f"FAB of the checkout: {a:.2f} s; staged app folder and its FAB: {b:.2f} s; {a / b:.1f}x; "
          f"the same {len(fab):,} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Regenerate the gRPC code from grid.proto: `python -m common.proto.generate [--out DIR]`.

The generated files are committed; tests/test_common_proto_current.py fails when they are stale.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PROTO = Path("common/proto/grid.proto")
GENERATED = ("grid_pb2.py", "grid_pb2.pyi", "grid_pb2_grpc.py")


def generate(out_dir: Path) -> list[Path]:
    """Run protoc (grpcio-tools) with the repository root as include path, so that the generated
    modules import each other as `common.proto.grid_pb2`."""
    from grpc_tools import protoc

    out_dir.mkdir(parents=True, exist_ok=True)
    args = ["protoc", f"-I{REPO}", f"--python_out={out_dir}", f"--pyi_out={out_dir}",
            f"--grpc_python_out={out_dir}", str(REPO / PROTO)]
    if protoc.main(args) != 0:
        raise RuntimeError(f"protoc failed on {PROTO}")
    return [out_dir / PROTO.parent / name for name in GENERATED]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=REPO, help="root to write common/proto/*_pb2*.py under")
    for path in generate(parser.parse_args().out):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())

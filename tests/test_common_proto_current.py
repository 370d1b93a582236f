"""The committed gRPC code is what grid.proto generates today."""

from __future__ import annotations

from common.proto.generate import GENERATED, REPO, generate


def test_generated_code_is_current(tmp_path):
    fresh = generate(tmp_path)
    for path in fresh:
        committed = REPO / "common" / "proto" / path.name
        assert committed.read_text() == path.read_text(), (
            f"{committed} is stale: run `python -m common.proto.generate` and commit the result"
        )
    assert [p.name for p in fresh] == list(GENERATED)

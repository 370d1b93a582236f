"""A request the grid's clock refuses (`ClockError`), with the gRPC status the service answers it with."""

from __future__ import annotations


class ClockError(Exception):
    """A request the clock refuses; `code` names the gRPC status (grpc.StatusCode member name)."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code

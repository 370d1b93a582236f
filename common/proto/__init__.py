"""The gRPC schema of the grid service (grid.proto) and its generated code."""

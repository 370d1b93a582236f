"""A plain TCP forwarder on loopback: every connection to it is copied, bytes as they come, to a
target, optionally from a source address of 127.0.0.0/8 (gRPC cannot choose a channel's own).

The grid's load bench gives each hostile client an address of its own with it; the network-fault
tests, and `fedv2g launch --forward-ev K` for bench.chaos, put one between an EV and the grid as a process
of its own and freeze it (SIGSTOP) to cut the connections through it without a FIN:

    python -m common.tcp_forward --port P --target HOST:PORT    # prints "listening" once it listens
"""

from __future__ import annotations

import argparse
import asyncio


async def _pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    try:
        while data := await reader.read(1 << 16):
            writer.write(data)
            await writer.drain()
    except OSError:  # a connection reset on either side ends the copy
        pass
    finally:
        writer.close()


async def start_forwarder(target: str, *, port: int = 0, source_ip: str | None = None) -> asyncio.Server:
    """Listen on 127.0.0.1:`port` (0: any free port) and forward each connection to `target`
    ("host:port"), connecting from `source_ip` when given. The server's own port is
    `server.sockets[0].getsockname()[1]`."""
    host, target_port = target.rsplit(":", 1)
    local_addr = None if source_ip is None else (source_ip, 0)

    async def forward(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        up_reader, up_writer = await asyncio.open_connection(host, int(target_port), local_addr=local_addr)
        await asyncio.gather(_pipe(reader, up_writer), _pipe(up_reader, writer))

    return await asyncio.start_server(forward, "127.0.0.1", port)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m common.tcp_forward", description=__doc__.splitlines()[0])
    p.add_argument("--port", type=int, required=True, help="port on 127.0.0.1 to listen on")
    p.add_argument("--target", required=True, help="host:port to forward each connection to")
    args = p.parse_args(argv)

    async def serve() -> None:
        server = await start_forwarder(args.target, port=args.port)
        print("listening", flush=True)
        await server.serve_forever()

    asyncio.run(serve())


if __name__ == "__main__":
    main()

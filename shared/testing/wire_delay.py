"""A loopback TCP proxy that adds latency on the wire: what the server sends back is held `delay_s` first.

For benchmarks of a remote policy under network delay: point the client at `url`, set `delay_s` between
runs. Bytes keep their order; each chunk read from the server is forwarded `delay_s` after it was read,
so a response is late by the delay (plus the loop's own scheduling, well under a millisecond here)
whatever its size. The request direction is not delayed: the whole delay lands on the round trip once.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading

from shared.runtime.ports import free_port

_CHUNK = 1 << 16


class WireDelay:
    def __init__(self, target_port: int, *, delay_s: float = 0.0, host: str = "127.0.0.1") -> None:
        self.target = (host, target_port)
        self.delay_s = delay_s
        self.port = free_port()
        self.url = f"http://{host}:{self.port}"
        self._host = host
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="wire-delay", daemon=True)
        self._server: asyncio.Server | None = None

    def __enter__(self) -> WireDelay:
        self._thread.start()
        asyncio.run_coroutine_threadsafe(self._listen(), self._loop).result(timeout=10)
        return self

    def __exit__(self, *exc: object) -> None:
        asyncio.run_coroutine_threadsafe(self._close(), self._loop).result(timeout=10)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=10)

    async def _listen(self) -> None:
        self._server = await asyncio.start_server(self._connection, self._host, self.port)

    async def _close(self) -> None:
        if self._server is not None:
            self._server.close()
        # connections a client keeps alive are cut, not waited for
        tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    async def _connection(self, client_r: asyncio.StreamReader, client_w: asyncio.StreamWriter) -> None:
        try:
            server_r, server_w = await asyncio.open_connection(*self.target)
        except OSError:
            client_w.close()
            return
        try:
            await asyncio.gather(
                self._pipe(client_r, server_w, delayed=False),
                self._pipe(server_r, client_w, delayed=True),
                return_exceptions=True,
            )
        except asyncio.CancelledError:  # the proxy is closing: end quietly (asyncio logs a cancelled handler)
            client_w.close()
            server_w.close()

    async def _pipe(self, src: asyncio.StreamReader, dst: asyncio.StreamWriter, *, delayed: bool) -> None:
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

        async def deliver() -> None:
            while True:
                due, data = await queue.get()
                if (wait := due - loop.time()) > 0:
                    await asyncio.sleep(wait)
                if not data:
                    break
                dst.write(data)
                await dst.drain()

        sender = asyncio.create_task(deliver())
        try:
            while data := await src.read(_CHUNK):
                queue.put_nowait((loop.time() + (self.delay_s if delayed else 0.0), data))
        except ConnectionError:
            pass
        queue.put_nowait((loop.time() + (self.delay_s if delayed else 0.0), b""))
        with contextlib.suppress(ConnectionError):
            await sender
        dst.close()

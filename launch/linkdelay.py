#!/usr/bin/env python3
"""A TCP relay that delays each direction by a fixed time: a link of known latency
between two hosts' gateways on one machine (this kernel has no `tc netem`).

    launch/linkdelay.py LISTEN_PORT TARGET_PORT DELAY_MS [--cut-at S --cut-for S]

Every chunk read on one side is written to the other DELAY_MS after it arrived, in
order. With --cut-at/--cut-for, nothing is forwarded (both ways) from S seconds after
the first connection for the given seconds, then everything held is released: a
partition that heals. Runs until killed.
"""
import argparse
import asyncio
import time


async def pump(reader, writer, delay, cut):
    queue = asyncio.Queue()

    async def release():
        while True:
            due, data = await queue.get()
            if data is None:
                writer.close()
                return
            while True:
                now = time.monotonic()
                hold = max(due - now, cut.until - now if cut.active(now) else 0.0)
                if hold <= 0:
                    break
                await asyncio.sleep(hold)
            writer.write(data)
            await writer.drain()

    task = asyncio.create_task(release())
    while True:
        data = await reader.read(65536)
        queue.put_nowait((time.monotonic() + delay, data or None))
        if not data:
            break
    await task


class Cut:
    def __init__(self, at, length):
        self.at, self.length, self.start, self.until = at, length, None, 0.0

    def arm(self):
        if self.start is None and self.length > 0:
            self.start = time.monotonic() + self.at
            self.until = self.start + self.length

    def active(self, now):
        return self.start is not None and self.start <= now < self.until


async def main():
    p = argparse.ArgumentParser()
    p.add_argument("listen", type=int)
    p.add_argument("target", type=int)
    p.add_argument("delay_ms", type=float)
    p.add_argument("--cut-at", type=float, default=0.0)
    p.add_argument("--cut-for", type=float, default=0.0)
    a = p.parse_args()
    delay, cut = a.delay_ms / 1000.0, Cut(a.cut_at, a.cut_for)

    async def serve(reader, writer):
        cut.arm()
        up_r, up_w = await asyncio.open_connection("127.0.0.1", a.target)
        for s in (writer, up_w):
            sock = s.get_extra_info("socket")
            if sock is not None:
                import socket
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        await asyncio.gather(pump(reader, up_w, delay, cut), pump(up_r, writer, delay, cut))

    server = await asyncio.start_server(serve, "127.0.0.1", a.listen)
    async with server:
        await server.serve_forever()


asyncio.run(main())

"""What a lockstep turn costs on this machine: two processes taking turns over loopback TCP, sleeping
in `select` against polling with `mavlink_wire.spin_wait.SpinWait` (what the server and the autopilot do).

Each side does `--work-us` of busy work per turn (the server's frame, the autopilot's step), sends a
message of a HIL frame's size (300 bytes) or an answer's (40), and waits for the other's. `--pairs K`
runs K such pairs at once: with more pairs than cores, polling must give the cores away. Printed: the
turn (send to send) per mode, its ratio, and each mode's CPU per turn.

    .venv/bin/python benchmarks/spin_wait.py [--turns 5000] [--work-us 150 200] [--pairs 1]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import select
import socket
import statistics
import time

from mavlink_wire.spin_wait import SpinWait


def _busy(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def _wait(sock: socket.socket, spin: SpinWait | None) -> None:
    if spin is not None:
        spin.begin()
        while True:
            try:
                if sock.recv(4096):
                    spin.end()
                    return
            except BlockingIOError:
                pass
            if not spin.spin():
                break
    select.select([sock], [], [], 5.0)
    sock.recv(4096)
    if spin is not None:
        spin.end()


def _answerer(port: int, turns: int, work_s: float, poll: bool) -> None:
    sock = socket.create_connection(("127.0.0.1", port))
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.setblocking(False)
    spin = SpinWait() if poll else None
    for _ in range(turns):
        _wait(sock, spin)
        _busy(work_s)
        sock.send(b"a" * 40)
    sock.close()


def _pair(turns: int, work_s: tuple[float, float], poll: bool, out: multiprocessing.Queue) -> None:
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    child = multiprocessing.Process(
        target=_answerer, args=(listener.getsockname()[1], turns, work_s[1], poll)
    )
    child.start()
    sock, _ = listener.accept()
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.setblocking(False)
    spin = SpinWait() if poll else None
    cpu0, t0 = time.process_time(), time.perf_counter()
    for _ in range(turns):
        _busy(work_s[0])
        sock.send(b"f" * 300)
        _wait(sock, spin)
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    child.join()
    out.put((wall / turns, cpu / turns, None if spin is None else spin.spun / turns))


def run(turns: int, work_s: tuple[float, float], pairs: int, poll: bool) -> tuple[float, float, float | None]:
    """Median turn (s), median CPU of the frame side per turn (s), share of waits caught polling."""
    ctx = multiprocessing.get_context("fork")
    out = ctx.Queue()
    procs = [ctx.Process(target=_pair, args=(turns, work_s, poll, out)) for _ in range(pairs)]
    for p in procs:
        p.start()
    results = [out.get() for _ in procs]
    for p in procs:
        p.join()
    polled = [r[2] for r in results if r[2] is not None]
    return (statistics.median(r[0] for r in results), statistics.median(r[1] for r in results),
            statistics.median(polled) if polled else None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--turns", type=int, default=5000)
    parser.add_argument("--work-us", type=float, nargs=2, default=(150.0, 200.0),
                        metavar=("FRAME", "ANSWER"), help="busy work per turn on each side")
    parser.add_argument("--pairs", type=int, default=1)
    args = parser.parse_args()
    work = (args.work_us[0] * 1e-6, args.work_us[1] * 1e-6)
    print(f"{args.pairs} pair(s), {args.turns} turns, work {args.work_us[0]:g} + {args.work_us[1]:g} us "
          f"a turn; {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")
    sleep_turn, sleep_cpu, _ = run(args.turns, work, args.pairs, poll=False)
    poll_turn, poll_cpu, polled = run(args.turns, work, args.pairs, poll=True)
    ideal = sum(work)
    print(f"  sleeping in select: turn {sleep_turn * 1e6:.1f} us "
          f"(overhead {(sleep_turn - ideal) * 1e6:.1f}), frame side's CPU {sleep_cpu * 1e6:.1f} us")
    print(f"  polling first:      turn {poll_turn * 1e6:.1f} us "
          f"(overhead {(poll_turn - ideal) * 1e6:.1f}), frame side's CPU {poll_cpu * 1e6:.1f} us, "
          f"{100 * (polled or 0):.0f} % of waits caught polling")
    print(f"  polling / sleeping: {poll_turn / sleep_turn:.2f}")


if __name__ == "__main__":
    main()

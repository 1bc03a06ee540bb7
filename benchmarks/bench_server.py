"""Load on the management server from simulated RSUs (asyncio, loopback only).

A fleet of N RSUs: each RSU, every ``--period`` seconds (10 s, the server's
suggested poll interval), makes the request the real agent makes
(``rfbump.rsu.sync``): one ``POST /api/v1/device/sync`` carrying its telemetry
sample and the desired-settings version it holds (the settings poll), at a
random phase. The load is open-loop: requests are due at fixed times whether or
not the server keeps up, and a request's latency is counted from the time it
was due (so a server that falls behind shows it, no coordinated omission).

For each database (SQLite file, and a PostgreSQL server this script starts
itself with Debian's ``postgresql``), fleets of growing size are run for
``--duration`` seconds each; for each it prints sustained syncs/s, reports/s
(telemetry samples acknowledged per second), p50/p99 latency, the largest
fleet whose p99 stays under 100 ms, and the CPU split over the measured window
(cores used by the server's processes, PostgreSQL's, the load generator's,
and everything else on the machine). Baseline, measured in the same run: the
same fleet with the two calls the agent made before the combined one (a
telemetry ``POST`` and a conditional settings ``GET``).

The load generator runs in its own process (raw asyncio streams, HTTP/1.1
keep-alive over ``--conns`` connections, uvloop when installed), so its CPU is
measured apart. The fleet is provisioned straight into the database (the
credential digests the API would store), not through 10,000 admin API calls,
as a fleet already online (seen just now), so the figures are the steady state.

Run::

    .venv/bin/python benchmarks/bench_server.py            # SQLite and PostgreSQL
    .venv/bin/python benchmarks/bench_server.py --databases postgres --json
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import pathlib
import random
import subprocess
import sys
import tempfile
import time
from typing import Any

import numpy as np

ADMIN_PASSWORD = "bench-admin-password"


# --- a minimal HTTP/1.1 keep-alive client (the load generator must be cheap) ---------


class Conn:
    """One persistent HTTP/1.1 connection to 127.0.0.1."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def open(self) -> None:
        self.reader, self.writer = await asyncio.open_connection("127.0.0.1", self.port)

    async def request(self, raw: bytes) -> int:
        if self.writer is None:
            await self.open()
        assert self.reader is not None
        assert self.writer is not None
        self.writer.write(raw)
        head = await self.reader.readuntil(b"\r\n\r\n")
        status = int(head[9:12])
        length = 0
        for line in head.split(b"\r\n"):
            if line[:15].lower() == b"content-length:":
                length = int(line[15:])
        if length:
            await self.reader.readexactly(length)
        return status


def _get(path: str, token: str, etag: str | None) -> bytes:
    extra = f"If-None-Match: {etag}\r\n" if etag else ""
    return (
        f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {token}\r\n{extra}\r\n"
    ).encode()


def _post(path: str, token: str, body: bytes) -> bytes:
    return (
        f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {token}\r\n"
        f"Content-Type: application/json\r\nContent-Length: {len(body)}\r\n\r\n"
    ).encode() + body


# --- server and fleet --------------------------------------------------------------


def provision(url: str, n: int) -> list[str]:
    """Create ``n`` RSUs directly in the database; return their credentials."""
    from sqlalchemy import delete

    from rfbump.server import security
    from rfbump.server.db import make_engine, make_sessionmaker, now_ms, upgrade
    from rfbump.server.models import Rsu, Shadow, Telemetry
    from rfbump.server.services import default_settings

    engine = make_engine(url)
    upgrade(engine)
    creds = []
    with make_sessionmaker(engine)() as db:
        db.execute(delete(Telemetry))
        db.execute(delete(Shadow))
        db.execute(delete(Rsu))
        t = now_ms()
        doc = default_settings("Africa/Lagos")
        rsus, shadows = [], []
        for i in range(1, n + 1):
            cred, digest = security.new_device_credential(i)
            creds.append(cred)
            rsus.append(dict(id=i, name=f"bench {i}", road="bench", carriageway="",
                             timezone="Africa/Lagos", permissions={}, credential_hash=digest,
                             created_ms=t, last_seen_ms=t))  # fmt: skip
            shadows.append(dict(rsu_id=i, desired=doc, desired_version=1, desired_ms=t,
                                desired_by="bench"))  # fmt: skip
        db.execute(Rsu.__table__.insert(), rsus)
        db.execute(Shadow.__table__.insert(), shadows)
        db.commit()
    engine.dispose()
    return creds


def start_server(
    url: str, port: int, workers: int, workdir: pathlib.Path
) -> subprocess.Popen[bytes]:
    from rfbump.server.pgcluster import wait_for_port

    env = {**os.environ, "RFBUMP_ADMIN_PASSWORD": ADMIN_PASSWORD, "RFBUMP_DB_POOL_SIZE": "20"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "rfbump", "serve", "--port", str(port), "--database-url", url,
         "--workers", str(workers), "--log-level", "warning"],
        cwd=workdir, env=env, stdout=(workdir / "server.log").open("ab"), stderr=subprocess.STDOUT,
    )  # fmt: skip
    wait_for_port("127.0.0.1", port, 60)
    import httpx

    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/health", timeout=2).status_code == 200:
                return proc
        except httpx.TransportError:
            pass
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    log = (workdir / "server.log").read_text(errors="replace")[-3000:]
    raise SystemExit(f"bench_server: the server did not start:\n{log}")


# --- CPU accounting (Linux /proc) ------------------------------------------------------

_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _proc_table() -> dict[int, tuple[int, float]]:
    """``pid -> (ppid, cpu seconds used)`` of every process."""
    out: dict[int, tuple[int, float]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat", "rb") as f:
                stat = f.read()
        except OSError:
            continue
        fields = stat[stat.rfind(b")") + 2 :].split()
        out[int(d)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) / _TICK)
    return out


def _tree_cpu(table: dict[int, tuple[int, float]], root: int) -> float:
    """CPU seconds of ``root`` and all its descendants."""
    total, todo = 0.0, [root]
    children: dict[int, list[int]] = {}
    for pid, (ppid, _) in table.items():
        children.setdefault(ppid, []).append(pid)
    while todo:
        pid = todo.pop()
        if pid in table:
            total += table[pid][1]
        todo.extend(children.get(pid, []))
    return total


def _machine_cpu() -> float:
    """CPU seconds used by the whole machine (all cores, not idle or iowait)."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    return (sum(v) - v[3] - v[4]) / _TICK


class CpuSplit:
    """CPU seconds used by the server, PostgreSQL, the load generator and the rest."""

    def __init__(self, roots: dict[str, int | None]) -> None:
        self.roots = roots
        self.t0 = time.monotonic()
        self.start = self._sample()

    def _sample(self) -> dict[str, float]:
        table = _proc_table()
        out = {k: _tree_cpu(table, pid) for k, pid in self.roots.items() if pid}
        out["machine"] = _machine_cpu()
        return out

    def stop(self) -> dict[str, float]:
        """Cores used on average by each part over the window (1.0 = one core busy)."""
        end = self._sample()
        wall = time.monotonic() - self.t0
        used = {k: (end[k] - self.start.get(k, 0.0)) / wall for k in end}
        used["others"] = max(used["machine"] - sum(v for k, v in used.items() if k != "machine"), 0)
        return {f"{k}_cores": round(v, 3) for k, v in used.items()}


# --- the load ----------------------------------------------------------------------------


def _sync_body(desired_version: int, sample: dict[str, Any]) -> bytes:
    return json.dumps({"desired_version": desired_version, "telemetry": [sample]}).encode()


async def run_fleet(
    port: int, creds: list[str], duration_s: float, period_s: float, conns: int, api: str
) -> dict[str, Any]:
    """Open-loop load of ``len(creds)`` RSUs for ``duration_s``; return the figures.

    ``api="sync"``: each RSU makes one ``POST /api/v1/device/sync`` per period
    (its telemetry sample, the desired version it holds). ``api="separate"``:
    the same RSU as two calls, a telemetry ``POST`` and a conditional settings
    ``GET`` (the API before the combined call).
    """
    rng = random.Random(7)
    n = len(creds)
    queue: asyncio.Queue[tuple[float, bytes, str] | None] = asyncio.Queue()
    lat_ms: list[float] = []
    statuses: dict[int, int] = {}
    reports_ok = [0]
    t0 = time.perf_counter() + 0.5
    # Schedule: each RSU has a phase; at phase + k * period it syncs.
    events: list[tuple[float, int]] = []
    for i in range(n):
        phase = rng.uniform(0, period_s)
        k = 0
        while phase + k * period_s < duration_s:
            events.append((phase + k * period_s, i))
            k += 1
    events.sort()
    counter = [0]

    async def producer() -> None:
        for at, i in events:
            delay = t0 + at - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            counter[0] += 1
            sample = {"at_ms": 1_700_000_000_000 + int(at * 1000) + counter[0],
                      "battery_soc": 0.8, "solar_power_w": 10.0, "consumption_w": 2.0,
                      "beacons_sent": counter[0], "uptime_s": at}  # fmt: skip
            due = t0 + at
            if api == "sync":
                body = _sync_body(1, sample)
                await queue.put((due, _post("/api/v1/device/sync", creds[i], body), "sync"))
            else:
                body = json.dumps({"samples": [sample]}).encode()
                await queue.put((due, _post("/api/v1/device/telemetry", creds[i], body), "report"))
                await queue.put((due, _get("/api/v1/device/settings", creds[i], '"v1"'), "poll"))
        for _ in range(conns):
            await queue.put(None)

    async def worker() -> None:
        conn = Conn(port)
        await conn.open()
        while True:
            item = await queue.get()
            if item is None:
                return
            due, raw, kind = item
            status = 599
            for _attempt in range(3):  # the server may close an idle keep-alive connection
                try:
                    status = await conn.request(raw)
                    break
                except (ConnectionError, asyncio.IncompleteReadError):
                    conn = Conn(port)
                    try:
                        await conn.open()
                    except OSError:
                        await asyncio.sleep(0.05)
            done = time.perf_counter()
            lat_ms.append((done - due) * 1000.0)
            if kind in ("sync", "report") and status == 200:
                reports_ok[0] += 1
            statuses[status] = statuses.get(status, 0) + 1

    start = time.perf_counter()
    await asyncio.gather(producer(), *(worker() for _ in range(conns)))
    wall = time.perf_counter() - start - 0.5
    lat = np.asarray(lat_ms)
    ok = sum(v for k, v in statuses.items() if k < 400)
    return {
        "rsus": n,
        "api": api,
        "requests": int(lat.size),
        "requests_per_s": lat.size / wall,
        "reports_per_s": reports_ok[0] / wall,
        "p50_ms": float(np.percentile(lat, 50)),
        "p99_ms": float(np.percentile(lat, 99)),
        "max_ms": float(lat.max()),
        "errors": int(lat.size - ok),
        "statuses": {str(k): v for k, v in sorted(statuses.items())},
    }


def loadgen_main(spec_file: str) -> None:
    """The load generator's own process: run the fleet, print the figures as JSON."""
    spec = json.loads(pathlib.Path(spec_file).read_text())
    try:
        import uvloop

        uvloop.install()
    except ImportError:
        pass
    creds = spec["creds"]
    if spec.get("warmup"):
        asyncio.run(run_fleet(spec["port"], creds[:200], 3.0, 1.0, spec["conns"], spec["api"]))
    print("measuring", flush=True)
    r = asyncio.run(
        run_fleet(spec["port"], creds, spec["duration"], spec["period"], spec["conns"], spec["api"])
    )
    print(json.dumps(r), flush=True)


def _postmaster_pid(url: str, pg: Any) -> int | None:
    if pg is None:
        return None
    try:
        return int((pg.data / "postmaster.pid").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def run_loadgen(
    port: int,
    creds: list[str],
    args: argparse.Namespace,
    api: str,
    workdir: pathlib.Path,
    roots: dict[str, int | None],
    warmup: bool,
) -> dict[str, Any]:
    """Run the load generator in its own process; add the CPU split of the run."""
    spec = workdir / "loadgen.json"
    spec.write_text(json.dumps({"port": port, "creds": creds, "duration": args.duration,
                                "period": args.period, "conns": args.conns, "api": api,
                                "warmup": warmup}))  # fmt: skip
    gen = subprocess.Popen(
        [sys.executable, __file__, "--loadgen", str(spec)], stdout=subprocess.PIPE, text=True
    )
    assert gen.stdout is not None
    first = gen.stdout.readline()  # "measuring": start-up and warm-up are not in the CPU split
    cpu = CpuSplit({**roots, "loadgen": gen.pid})
    line = gen.stdout.readline()
    split = cpu.stop()
    gen.wait(60)
    if gen.returncode != 0 or first.strip() != "measuring" or not line.strip():
        raise SystemExit(f"bench_server: the load generator failed ({gen.returncode})")
    result: dict[str, Any] = json.loads(line)
    result["cpu"] = split
    return result


def bench_database(
    name: str,
    url: str,
    fleets: list[int],
    args: argparse.Namespace,
    workdir: pathlib.Path,
    pg: Any = None,
) -> dict[str, Any]:
    from rfbump.server.pgcluster import free_port

    results = []
    largest = None
    baseline = None
    for n in fleets:
        creds = provision(url, n)
        port = free_port()
        proc = start_server(url, port, args.workers, workdir)
        roots = {"server": proc.pid, "postgres": _postmaster_pid(url, pg)}
        try:
            if proc.poll() is not None:
                raise SystemExit("bench_server: the server exited")
            r = run_loadgen(port, creds, args, "sync", workdir, roots, warmup=True)
            if baseline is None and n >= args.baseline_fleet:
                b = run_loadgen(port, creds, args, "separate", workdir, roots, warmup=False)
                baseline = {"rsus": n, "separate_calls": b, "sync": r}
        except BaseException:
            print((workdir / "server.log").read_text(errors="replace")[-3000:], file=sys.stderr)
            raise
        finally:
            proc.terminate()
            proc.wait(20)
        results.append(r)
        held = r["p99_ms"] < 100.0 and r["errors"] == 0
        c = r["cpu"]
        print(
            f"  {name:10s} {n:6d} RSUs  {r['requests_per_s']:7.1f} syncs/s  "
            f"{r['reports_per_s']:7.1f} reports/s  p50 {r['p50_ms']:7.1f} ms  "
            f"p99 {r['p99_ms']:8.1f} ms  errors {r['errors']}  {'held' if held else 'NOT held'}"
            f"  cores: server {c['server_cores']:.2f} db {c.get('postgres_cores', 0):.2f} "
            f"loadgen {c['loadgen_cores']:.2f} others {c['others_cores']:.2f}",
            flush=True,
        )
        if held:
            largest = n
        elif not args.keep_going:
            break
    return {"database": name, "fleets": results, "largest_fleet_p99_under_100ms": largest,
            "baseline_separate_calls": baseline}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fleets", default="1000,2000,4000,7000,10000")
    ap.add_argument("--duration", type=float, default=20.0, help="seconds per fleet size")
    ap.add_argument("--period", type=float, default=10.0, help="seconds between an RSU's syncs")
    ap.add_argument("--conns", type=int, default=64, help="keep-alive connections")
    ap.add_argument("--workers", type=int, default=2, help="server worker processes")
    ap.add_argument("--databases", default="sqlite,postgres")
    ap.add_argument("--baseline-fleet", type=int, default=2000,
                    help="fleet size at which the separate-calls baseline runs")  # fmt: skip
    ap.add_argument("--keep-going", action="store_true", help="go on past the first miss")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--loadgen", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.loadgen:
        loadgen_main(args.loadgen)
        return
    fleets = [int(x) for x in args.fleets.split(",")]
    out: list[dict[str, Any]] = []
    with open("/proc/loadavg") as f:
        load = f.read().split()[:3]
    with tempfile.TemporaryDirectory(prefix="rfbump-bench-") as tmp:
        work = pathlib.Path(tmp)
        print(f"bench_server: {os.cpu_count()} cores (load average {' '.join(load)}), "
              f"{args.workers} server workers, {args.conns} connections, {args.duration:g} s "
              f"per fleet, one sync (telemetry sample + settings poll) per RSU every "
              f"{args.period:g} s", flush=True)  # fmt: skip
        for db in args.databases.split(","):
            if db == "sqlite":
                out.append(bench_database("sqlite", f"sqlite:///{work / 'bench.db'}", fleets,
                                          args, work))  # fmt: skip
            elif db == "postgres":
                from rfbump.server.pgcluster import TempPostgres

                with TempPostgres() as pg:
                    url = pg.create_database("bench")
                    out.append(bench_database("postgresql", url, fleets, args, work, pg))
    for r in out:
        b = r["baseline_separate_calls"]
        largest = r["largest_fleet_p99_under_100ms"]
        print(f"{r['database']}: largest fleet with p99 < 100 ms: {largest} RSUs "
              "(target on PostgreSQL: 10000)")  # fmt: skip
        if b:
            sep, syn = b["separate_calls"], b["sync"]
            print(
                f"  baseline at {b['rsus']} RSUs, separate telemetry POST + settings GET: "
                f"{sep['requests_per_s']:.0f} req/s, p50/p99 {sep['p50_ms']:.1f}/"
                f"{sep['p99_ms']:.1f} ms, server {sep['cpu']['server_cores']:.2f} cores; "
                f"one sync call: p50/p99 {syn['p50_ms']:.1f}/{syn['p99_ms']:.1f} ms, "
                f"server {syn['cpu']['server_cores']:.2f} cores"
            )
    if args.json:
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

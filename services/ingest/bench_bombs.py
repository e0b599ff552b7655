"""``dtccl bench bombs``: what concurrent decompression bombs cost a real ingest server.

The attack of issue 18: a 13 kB zstd clip that inflates to 400 MiB took ingest from 125 to
925 MiB RSS; four at once peaked at ~4 GB and 2.8 GB stayed in use. Here a real server
(``python -m services.ingest``, uvicorn, SQLite registry, filesystem store, in a child
process) gets ``bombs`` such clips at once from as many client threads, ``rounds`` times,
from a registered bus (REST authenticates before reading a body). The server's memory is
read from ``/proc/<pid>/status``: ``VmRSS`` after a warm-up (the baseline: one bomb and one
non-MCAP body already taken, so the reader and zstd are loaded), the peak (``VmHWM``,
reset after the warm-up through ``clear_refs``, and sampled ``VmRSS`` every 10 ms as a
cross-check) and ``VmRSS`` 1 s after the last answer.

``slots`` sets ``DTCCL_INTAKE_SLOTS``: with the default 8 every bomb is validated at once, so
the figure measures the decompression budget alone, not the concurrency cap (with fewer
slots the rest are answered 503 before their bodies are read). Goal: peak <= 512 MiB and back
to baseline (+ 16 MiB) after. Linux only (``/proc``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

BUS = "bus-bomb"
GOAL_PEAK_MIB = 512
BACK_TO_BASELINE_MIB = 16


def _status_kib(pid: int, field: str) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"no {field} in /proc/{pid}/status")


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_ready(client: Any, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"ingest server exited with {proc.returncode}")
        try:
            if client.get("/readyz").status_code == 200:
                return
        except Exception:  # not listening yet
            pass
        time.sleep(0.2)
    raise RuntimeError("ingest server did not become ready")


def bench_bombs(
    *,
    bombs: int = 8,
    rounds: int = 3,
    slots: int = 8,
    kind: str = "zeros",
    checkout: str | None = None,
) -> dict[str, Any]:
    """Figures of ``rounds`` rounds of ``bombs`` concurrent bombs (module docstring).
    ``kind``: ``zeros`` (13 kB inflating to 400 MiB: ``bombs.zstd_bomb``) or ``budget`` (0.8 MB
    inflating to exactly the 16 MiB budget, the costliest file the scan lets through:
    ``bombs.budget_bomb``). ``checkout``: serve another checkout's ingest (its root, with
    its ``.venv``), to measure the code before a change the same way."""
    import httpx

    from dtccl.clips.reader import MAX_INFLATE_BYTES
    from services.ingest.bombs import BOMB_INFLATED, budget_bomb, zstd_bomb
    from services.registry import Registry
    from services.registry.migrate import upgrade_database

    if kind not in ("zeros", "budget"):
        raise ValueError(f"bomb kind {kind!r}: zeros or budget")
    body = zstd_bomb() if kind == "zeros" else budget_bomb()
    inflated = BOMB_INFLATED if kind == "zeros" else MAX_INFLATE_BYTES
    with tempfile.TemporaryDirectory(prefix="dtccl-bombs-") as tmp:
        url = f"sqlite:///{Path(tmp) / 'registry.db'}"
        upgrade_database(url)
        registry = Registry(url)
        _, token = registry.register_bus(BUS)
        registry.dispose()
        port = _free_port()
        env = {
            **os.environ,
            "DTCCL_DATA_DIR": tmp,
            "DTCCL_DATABASE_URL": url,
            "DTCCL_INTAKE_SLOTS": str(slots),
            "DTCCL_MIGRATE_ON_START": "false",
        }
        python = str(Path(checkout) / ".venv/bin/python") if checkout else sys.executable
        proc = subprocess.Popen(
            [python, "-m", "services.ingest", "--host", "127.0.0.1", "--port", str(port)],
            env=env,
            cwd=checkout,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        headers = {
            "X-Bus-Id": BUS,
            "Authorization": f"Bearer {token}",
            "Content-Type": "application/octet-stream",
        }
        base = f"http://127.0.0.1:{port}"
        try:
            with httpx.Client(base_url=base, timeout=120) as client:
                _wait_ready(client, proc)
                warm = [client.post("/clips", content=b, headers=headers) for b in (body, b"x")]
                warm_codes = [r.status_code for r in warm]
            time.sleep(0.5)
            baseline = _status_kib(proc.pid, "VmRSS")
            with open(f"/proc/{proc.pid}/clear_refs", "w") as f:
                f.write("5")  # resets VmHWM to the current RSS
            sampled = [baseline]
            done = threading.Event()

            def sample() -> None:
                while not done.is_set():
                    sampled.append(_status_kib(proc.pid, "VmRSS"))
                    time.sleep(0.01)

            sampler = threading.Thread(target=sample, daemon=True)
            sampler.start()
            codes: Counter[int] = Counter()
            lock = threading.Lock()
            t0 = time.perf_counter()
            for _ in range(rounds):
                start = threading.Barrier(bombs)

                def send(start: threading.Barrier = start) -> None:
                    with httpx.Client(base_url=base, timeout=120) as c:
                        start.wait()
                        code = c.post("/clips", content=body, headers=headers).status_code
                    with lock:
                        codes[code] += 1

                threads = [threading.Thread(target=send) for _ in range(bombs)]
                for t in threads:
                    t.start()
                for t in threads:
                    t.join()
            seconds = time.perf_counter() - t0
            time.sleep(1.0)
            done.set()
            sampler.join()
            peak = max(_status_kib(proc.pid, "VmHWM"), max(sampled))
            after = _status_kib(proc.pid, "VmRSS")
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    mib = 1024.0
    return {
        "server": checkout or "this checkout",
        "kind": kind,
        "bombs": bombs,
        "rounds": rounds,
        "intake_slots": slots,
        "bomb_bytes": len(body),
        "bomb_inflates_to": inflated,
        "warm_up_codes": warm_codes,
        "codes": {str(k): v for k, v in sorted(codes.items())},
        "seconds": round(seconds, 3),
        "baseline_rss_mib": round(baseline / mib, 1),
        "peak_rss_mib": round(peak / mib, 1),
        "after_rss_mib": round(after / mib, 1),
        "peak_over_baseline_mib": round((peak - baseline) / mib, 1),
        "goal_peak_mib": GOAL_PEAK_MIB,
        "peak_goal_met": peak / mib <= GOAL_PEAK_MIB,
        "back_to_baseline": (after - baseline) / mib <= BACK_TO_BASELINE_MIB,
    }


def bench_bombs_doc(args: Any) -> dict[str, Any]:
    """``dtccl bench bombs``: ``--rounds`` rounds of 8 bombs of each kind, 8 intake slots
    (every bomb validated at once) and the default 2; ``goal_met`` over all four."""
    rounds = max(1, getattr(args, "rounds", 1))
    runs = [
        bench_bombs(rounds=rounds, kind=kind, slots=slots)
        for kind in ("zeros", "budget")
        for slots in (8, 2)
    ]
    return {
        "goal_met": all(r["peak_goal_met"] and r["back_to_baseline"] for r in runs),
        "worst_peak_rss_mib": max(r["peak_rss_mib"] for r in runs),
        "runs": runs,
    }


__all__ = ["bench_bombs", "bench_bombs_doc"]

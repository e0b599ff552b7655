"""``make compose-test``: one round of the DTCCL loop through the compose stack, for real.

Builds the images (deploy/compose.local.yml: from a local Debian base, no registry), brings
the stack up in stages, and follows one round from the outside: the three fake buses drive in
their containers and send clips over the mutual-TLS router, ingest stores them in PostgreSQL
and the object-store volume, the Celery workers on Redis replay, augment, train and gate, the
gate signs and announces the release and every bus installs it. Mid-round it SIGKILLs a CPU
worker and the router and starts them again; at the end nothing may be lost (every stored
clip has its replay verdict, the round still promoted, every bus still reports). It checks the
dashboard and ``/models`` over the published port and that the router's zenoh is the Python
one's. Whatever happens, the stack goes ``down -v``: no container, network or volume is left.

Usage:  python deploy/local/compose_round.py [--out out/compose-round] [--max-minutes 25]
Needs DTCCL_POSTGRES_PASSWORD and DTCCL_REDIS_PASSWORD in the environment (the Makefile makes
throwaway ones); the fleet CA, identities and release keys are made fresh for the round.
Exit 0: the round passed; 1: it ran and a check failed; 2: it could not run (one line says
why: no engine, a port taken, a missing secret, an image that failed to build).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from engine import Engine, EngineError, last_line, port_taken

REPO = Path(__file__).resolve().parents[2]
PROJECT = "dtccl-ci"  # never a user's `dtccl` project
FILES = ["docker-compose.yml", "deploy/compose.local.yml", "deploy/local/compose.round.yml"]
BUSES = ("bus-01", "bus-02", "bus-03")
CLOUD_ROLES = ("router", "ingest", "gate")
SECRETS = ("DTCCL_POSTGRES_PASSWORD", "DTCCL_REDIS_PASSWORD")
PORTS = {7447: "the Zenoh router", 8100: "the dashboard"}
GATE = "http://127.0.0.1:8100"
CONTAINER_UID = 10001  # the images' `dtccl` user: it must read the mounted keys
# One image per Dockerfile; the other services reuse them (compose.local.yml).
BUILD_SERVICES = ("redis", "db", "migrate", "bus-01")
# A Celery worker's log line about a task: its name, id and what happened.
TASK_LINE = re.compile(r"Task (dtccl\.pipeline\.\w+)\[([0-9a-f-]+)\] (received|succeeded|raised)")
PREP_SPEC = {
    "policy": None,  # the shipped base policy, bootstrap's champion
    "replay_dir": "/var/lib/dtccl/replay-buffer",
    "replay_samples": 16,
    "seed": 0,
    "routes": [],
    "heldout_dir": "/var/lib/dtccl/heldout",
    "heldout": {
        "passes": 2,
        "seed": 9001,
        "kind": "slow_lead_guardrail",
        "routes": ["corridor-main"],
        "replay_runs": 1,
    },
}


class Stop(RuntimeError):
    """The round cannot go on; the message is the one line printed."""


class Round:
    def __init__(self, out: Path, max_minutes: float) -> None:
        self.out = out
        self.logs = out / "logs"
        self.deadline = time.monotonic() + max_minutes * 60
        self.t0 = time.monotonic()
        self.timeline: dict[str, float] = {}
        self.checks: dict[str, Any] = {}
        self.run_dir = Path(tempfile.mkdtemp(prefix="dtccl-compose-"))
        self.engine = Engine(self.run_dir)
        self.env: dict[str, str] = {}
        self.compose_bin = _compose_binary()
        self.viewer = ""  # the round's viewer token, made once the registry is migrated

    # -- plumbing --------------------------------------------------------------------------
    def say(self, msg: str) -> None:
        print(f"[compose {time.monotonic() - self.t0:6.1f}s] {msg}", file=sys.stderr, flush=True)

    def mark(self, name: str) -> None:
        self.timeline[name] = round(time.monotonic() - self.t0, 1)
        self.say(name)

    def compose(self, *args: str, timeout: float = 300, check: bool = True, **kw):
        cmd = [str(self.compose_bin), "-p", PROJECT, "--project-directory", str(REPO)]
        for f in FILES:
            cmd += ["-f", str(REPO / f)]
        r = subprocess.run(
            [*cmd, *args], env=self.env, timeout=timeout, text=True, check=False,
            capture_output=True, **kw,
        )  # fmt: skip
        if check and r.returncode != 0:
            raise Stop(f"docker compose {' '.join(args[:3])} failed: {last_line(r.stderr)}")
        return r

    def get(self, path: str) -> bytes:
        """``GATE + path`` with the round's viewer token."""
        request = urllib.request.Request(
            GATE + path, headers={"Authorization": f"Bearer {self.viewer}"}
        )
        with urllib.request.urlopen(request, timeout=10) as r:
            return bytes(r.read())

    def get_json(self, path: str) -> Any:
        return json.loads(self.get(path))

    def sql(self, query: str) -> str:
        r = self.compose(
            "exec", "-T", "-e", f"PGPASSWORD={self.env['DTCCL_POSTGRES_PASSWORD']}", "db",
            "psql", "-h", "127.0.0.1", "-U", "dtccl", "-d", "dtccl", "-tAc", query, check=False,
        )  # fmt: skip
        return r.stdout.strip() if r.returncode == 0 else ""

    def counts(self) -> dict[str, int]:
        q = (
            "select (select count(*) from clips), (select count(*) from verdicts), "
            "(select count(*) from verdicts where verdict='kept'), "
            "(select count(*) from training_runs), (select count(*) from promotion_log "
            "where actor = 'gate' and alias in ('champion', 'rejected'))"
        )
        row = self.sql(q).split("|")
        keys = ("clips", "verdicts", "kept", "training_runs", "gate_decisions")
        return dict(zip(keys, map(int, row), strict=True)) if len(row) == 5 else {}

    def wait(self, what: str, ready, every: float = 5.0):
        last_say = 0.0
        while True:
            value = ready()
            if value:
                return value
            if time.monotonic() > self.deadline:
                raise Stop(f"timed out waiting for {what} (counts {self.counts()})")
            if time.monotonic() - last_say > 30:
                self.say(f"still waiting for {what}: {self.counts()}")
                last_say = time.monotonic()
            time.sleep(every)

    # -- stages ----------------------------------------------------------------------------
    def preflight(self) -> None:
        missing = [s for s in SECRETS if not os.environ.get(s)]
        if missing:
            raise Stop(f"{missing[0]} is not set (a secret of the stack; deploy/env.example)")
        for port, who in PORTS.items():
            if port_taken(port):
                raise Stop(f"port {port} ({who}) is already taken on this host")
        if self.compose_bin is None:
            raise Stop("no Compose v2 binary: pip install compose-go (make setup does)")

    def identities(self) -> None:
        """A throwaway fleet CA, the router's config for its roster, an identity per party
        and the release key pair: what deploy/README.md's "Run it" makes by hand."""
        dtccl = [sys.executable, "-m", "dtccl_cli"]
        ca, pki, keys = self.run_dir / "ca", self.run_dir / "pki", self.run_dir / "keys"

        def run(*args: str) -> None:
            r = subprocess.run([*dtccl, *args], capture_output=True, text=True, check=False)
            if r.returncode != 0:
                raise Stop(f"dtccl {' '.join(args[:2])} failed: {r.stderr.strip()[-300:]}")

        run("keys", "generate", "--out", str(keys), "--name", "release")
        run("fleet", "ca", "--out", str(ca))
        for role in CLOUD_ROLES:
            run("fleet", "enroll", "--cloud", role, "--ca", str(ca), "--out", str(pki / role))
        for bus in BUSES:
            run("fleet", "enroll", bus, "--ca", str(ca), "--out", str(pki / bus))
        router_config = self.run_dir / "router.json5"
        run("fleet", "router-config", "--ca", str(ca), "--certs", "/etc/zenoh/certs",
            "--out", str(router_config))  # fmt: skip
        if os.geteuid() == 0:  # rootful engine: bind mounts keep the host's owner
            for path in [keys, pki, *pki.rglob("*"), *keys.rglob("*")]:
                os.chown(path, CONTAINER_UID, -1)
        self.env.update(
            DTCCL_PKI_DIR=str(pki),
            DTCCL_ROUTER_CONFIG=str(router_config),
            DTCCL_RELEASE_KEY_FILE=str(keys / "release.key"),
            DTCCL_RELEASE_PUB_FILE=str(keys / "release.pub"),
        )

    def build(self) -> None:
        done = self.engine.base_images(self.logs)
        self.say(f"base images: {done}")
        for service in BUILD_SERVICES:
            r = self.compose("build", service, timeout=1800, check=False)
            (self.logs / f"build-{service}.log").write_text(r.stdout + r.stderr)
            if r.returncode != 0:
                raise Stop(f"the image of {service} failed to build (log: "
                           f"{self.logs / f'build-{service}.log'})")  # fmt: skip
        self.mark("images built")

    def up(self) -> None:
        self.compose("up", "-d", "--no-build", "--pull", "never", "redis", "db", "zenoh")
        self.compose("run", "--rm", "--no-deps", "migrate", timeout=300)
        boot = self.compose("run", "--rm", "--no-deps", "bootstrap", timeout=300)
        self.checks["bootstrap"] = _last_json(boot.stdout)
        for bus in BUSES:
            self.compose("run", "--rm", "--no-deps", "migrate",
                         "python", "-m", "services.registry", "register-bus", bus)  # fmt: skip
        # The gate binds 0.0.0.0 in its container: its reads need a viewer token.
        made = self.compose("run", "--rm", "--no-deps", "migrate", "python", "-m",
                            "services.registry", "token", "create", "compose-round",
                            "--role", "viewer")  # fmt: skip
        self.viewer = made.stdout.strip().splitlines()[-1]
        self.mark("migrated, base policy v1 champion, buses registered, a viewer token")
        prep = self.compose(
            "run", "--rm", "--no-deps", "-T", "bootstrap", "sh", "-c",
            "cat > /tmp/prep.json && python -m services.demo.prep /tmp/prep.json",
            input=json.dumps(PREP_SPEC), timeout=900,
        )  # fmt: skip
        self.checks["prep"] = _last_json(prep.stdout)
        self.mark("replay buffer and held-out set ready")
        self.compose("up", "-d", "--no-build", "--pull", "never", "--no-deps", "ingest",
                     "worker-cpu", "trainer", "gate", "dashboard", *BUSES)  # fmt: skip
        self.mark("stack up")

    def follow(self) -> None:
        self.wait("the first stored clip", lambda: self.counts().get("clips", 0) >= 1)
        self.mark("first clip stored")
        # Chaos while the round is under way: a CPU worker dies hard in the middle of a task
        # (its replay of a clip), then the router.
        task = self.wait("a task running on worker-cpu", self.running_task, every=0.5)
        self.compose("kill", "-s", "SIGKILL", "worker-cpu")
        self.checks["killed_task"] = task
        self.compose("up", "-d", "--no-deps", "--no-build", "worker-cpu")
        self.mark(f"worker-cpu SIGKILLed during task {task} and started again")
        self.wait("a second stored clip", lambda: self.counts().get("clips", 0) >= 2)
        self.compose("kill", "-s", "SIGKILL", "zenoh")
        time.sleep(3)
        self.compose("up", "-d", "--no-deps", "--no-build", "zenoh")
        self.mark("router SIGKILLed and started again")
        self.wait("the gate's decision", lambda: self.counts().get("gate_decisions", 0) >= 1)
        self.mark("gate decided")
        models = self.get_json("/models")
        champion = _champion(models)
        self.checks["champion"] = champion
        if champion in (None, 1):
            raise Stop(f"the gate decided but no new champion: /promotions "
                       f"{self.get_json('/promotions')}")  # fmt: skip

        def every_bus_runs_it():
            # The fleet goes on recording and the loop on training: a bus may already run a
            # later promotion than the one seen here, never an older one.
            fleet = self.get_json("/fleet")
            self.checks["fleet"] = fleet
            running = {b["id"]: _version_number(b["running_version"]) for b in fleet}
            return all((running.get(b) or 0) >= champion for b in BUSES)

        self.wait(f"every bus running v{champion} or later", every_bus_runs_it)
        self.mark("every bus swapped")

    def running_task(self) -> str | None:
        """The id of a task worker-cpu has received and not finished, from its log."""
        log = self.compose("logs", "--no-color", "worker-cpu", check=False).stdout
        started, ended = [], set()
        for _name, task, what in TASK_LINE.findall(log):
            (started.append(task) if what == "received" else ended.add(task))
        pending = [t for t in started if t not in ended]
        return pending[-1] if pending else None

    def clip_tallies(self) -> dict[str, tuple[int, int, int, int]]:
        """Per bus, from its last status on /fleet: (recorded, acknowledged, in its spool,
        dropped)."""
        fleet = {b["id"]: b for b in self.get_json("/fleet")}
        keys = ("events", "clips_acked", "spool_depth", "clips_dropped")
        return {b: tuple(fleet[b][k] or 0 for k in keys) for b in BUSES}  # type: ignore[misc]

    def finish_checks(self) -> None:
        # Nothing lost, although a worker died under a task (it comes back after
        # DTCCL_VISIBILITY_TIMEOUT_S) and the router under every link. The buses go on
        # recording, so first a moment when no clip is in flight: every clip each bus
        # recorded acknowledged, its spool empty, none dropped; each acknowledged clip must
        # then be in the registry.
        def settled():
            t = self.clip_tallies()
            return t if all(r == a and s == 0 and d == 0 for r, a, s, d in t.values()) else None

        tallies = self.wait("every recorded clip acknowledged", settled, every=2.0)
        acked = sum(a for _, a, _, _ in tallies.values())
        self.checks["settled_recorded_acked_spooled_dropped"] = tallies
        # SIGTERM: each bus ends its scene and sends its last status.
        self.compose("stop", "-t", "90", *BUSES, timeout=180)

        def all_judged():
            c = self.counts()
            return c if c and c["verdicts"] == c["clips"] else None

        self.checks["counts"] = counts = self.wait("a verdict for every stored clip", all_judged)
        final = self.clip_tallies()  # a clip recorded since is acknowledged or still spooled
        self.checks["final_recorded_acked_spooled_dropped"] = final
        if counts["clips"] < acked:
            raise Stop(f"clips lost: the buses had {acked} acknowledged, the registry holds "
                       f"{counts['clips']} ({tallies})")  # fmt: skip
        if any(r != a + s or d for r, a, s, d in final.values()):
            raise Stop(f"clips lost on a bus: recorded/acked/spooled/dropped {final}")
        worker_log = self.compose("logs", "--no-color", "worker-cpu").stdout
        task = self.checks["killed_task"]
        if (task, "succeeded") not in {(t, w) for _, t, w in TASK_LINE.findall(worker_log)}:
            raise Stop(f"task {task}, killed with its worker, never ran to the end")
        page = self.get("/").decode()
        try:  # the published port is reachable from outside this host: reads need a token
            urllib.request.urlopen(GATE + "/models", timeout=10)
            self.checks["reads_refused_without_a_token"] = False
        except urllib.error.HTTPError as e:
            self.checks["reads_refused_without_a_token"] = e.code == 401
        if not self.checks["reads_refused_without_a_token"]:
            raise Stop("the gate's published port answers reads without a token")
        self.checks["dashboard_names_every_bus"] = all(b in page for b in BUSES)
        if not self.checks["dashboard_names_every_bus"]:
            raise Stop("the dashboard page does not name every bus")
        logs = self.compose("logs", "--no-color", "zenoh").stdout
        router = _router_version(logs)
        image = self.compose("run", "--rm", "--no-deps", "-T", "migrate", "python", "-c",
                             "from importlib.metadata import version as v;"
                             "print(v('eclipse-zenoh'))").stdout.strip()  # fmt: skip
        self.checks["zenoh"] = {"router": router, "services": image}
        if router != image:
            raise Stop(f"the router runs zenoh {router}, the services {image}")
        self.mark("checks passed")

    def teardown(self) -> None:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second SIGTERM must not cut it short
        if self.env:
            r = self.compose("logs", "--no-color", "--timestamps", check=False, timeout=120)
            (self.logs / "stack.log").write_text(r.stdout + r.stderr)
            r = self.compose("down", "-v", "--remove-orphans", "-t", "10", check=False)
            if r.returncode != 0:
                self.say(f"down -v failed: {r.stderr.strip()[-300:]}")
            left = subprocess.run(
                [self.engine.cli(), "ps", "-a", "-q", "--filter",
                 f"label=com.docker.compose.project={PROJECT}"],
                env=self.env, capture_output=True, text=True, check=False,
            ).stdout.split()  # fmt: skip
            self.checks["left_behind"] = len(left)
        self.engine.stop()
        shutil.rmtree(self.run_dir, ignore_errors=True)

    def run(self) -> int:
        self.out.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(self.logs, ignore_errors=True)
        self.logs.mkdir(parents=True)
        failure, code = None, 0
        try:
            self.preflight()
            self.env = self.engine.start()  # this process's environment: the secrets too
            self.identities()
            self.build()
            try:
                self.up()
                self.follow()
                self.finish_checks()
            except Stop as exc:
                failure, code = str(exc), 1
        except (Stop, EngineError) as exc:
            failure, code = str(exc), 2
        except subprocess.TimeoutExpired as exc:
            failure, code = f"timed out: {' '.join(map(str, exc.cmd[-4:]))}", 1
        except KeyboardInterrupt:
            failure, code = "interrupted (SIGINT or SIGTERM)", 1
        finally:
            self.teardown()
        if self.checks.get("left_behind"):
            failure = failure or f"{self.checks['left_behind']} containers left after down -v"
            code = code or 1
        summary = {
            "passed": failure is None,
            "failure": failure,
            "engine": self.engine.kind,
            "wall_s": round(time.monotonic() - self.t0, 1),
            "timeline_s": self.timeline,
            "checks": self.checks,
        }
        (self.out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
        if failure:
            print(f"compose-test: {failure}", file=sys.stderr)
        else:
            self.say(f"round passed in {summary['wall_s']} s ({self.out / 'summary.json'})")
        return code


def _compose_binary() -> Path | None:
    try:
        import compose  # the compose-go wheel: the binary lies in its package folder
    except ImportError:
        return None
    path = Path(compose.__file__).parent / "docker-compose"
    return path if path.is_file() else None


def _last_json(text: str) -> Any:
    for line in reversed(text.strip().splitlines()):
        try:
            return json.loads(line)
        except ValueError:
            continue
    return None


def _champion(models: list[dict[str, Any]]) -> int | None:
    """The champion version in ``GET /models`` (a list of ``{name, aliases}``)."""
    for m in models:
        if "champion" in m["aliases"]:
            return int(m["aliases"]["champion"])
    return None


def _version_number(running: str | None) -> int | None:
    """``planner@3`` -> 3 (a bus's running version on /fleet); None before it reported."""
    tail = (running or "").rpartition("@")[2]
    return int(tail) if tail.isdigit() else None


def _router_version(logs: str) -> str | None:
    marker = "zenoh "
    for line in logs.splitlines():
        if "router up" in line and marker in line:
            return line.split(marker, 1)[1].split()[0]
    return None


def _sigterm_interrupts(*_: object) -> None:
    raise KeyboardInterrupt  # the same teardown as Ctrl-C: down -v, then the summary


def main(argv: list[str] | None = None) -> int:
    signal.signal(signal.SIGTERM, _sigterm_interrupts)
    parser = argparse.ArgumentParser(prog="compose_round.py", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "out" / "compose-round")
    parser.add_argument("--max-minutes", type=float, default=25.0)
    args = parser.parse_args(argv)
    return Round(args.out, args.max_minutes).run()


if __name__ == "__main__":
    raise SystemExit(main())

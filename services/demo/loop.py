"""The whole loop on one machine, embedded (``python -m services.demo``).

One process tree on 127.0.0.1, free ports, everything under ``config.out``:

- this process: the in-process Zenoh router (``InProcessRouter``), the registry (SQLite,
  migrated) and object store, bootstrap (base policy → v1 ``champion``; a demo-only ed25519
  key pair the buses pin), a ``FleetMonitor`` (statuses → the registry's fleet view) and a
  subscription to the buses' update reports; it sends the round's training request and
  watches the registry;
- children (each opens its own Zenoh session: sessions do not survive ``fork``):
  ``services.demo.prep`` (replay buffer, held-out set), two Celery workers on the
  filesystem broker (``replay,augment`` and ``train,gate``, ``--pool=solo``; the gate's
  publishes over Zenoh), ingest (REST + Zenoh bridge, Celery enqueue), the gate dashboard,
  and one edge agent per bus (fake bus over the simulator, shipped base policy).

One round: clips acked → verdicts → triplets → training → gate decision → if promoted, the
signed release is announced and every bus verifies and swaps (their update reports and
statuses are awaited); if rejected, the buses keep v1 and the summary says why. Then every
child is stopped by its pid and every session closed. No wall-clock budget decides success:
the round waits as long as its stages take (progress every 30 s); only ``max_minutes``, when
set, ends it, with the stage it was waiting for.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import sys
import threading
import time
import urllib.request
from dataclasses import asdict
from pathlib import Path
from typing import Any

from dtccl.errors import DtcclError
from services.demo.config import DemoConfig
from services.demo.processes import REPO, Child, Terminated, Tree, sigterm_stops_the_round

MODEL = "planner"  # the registry's model name and the one the buses run
REQUEST_ID = "demo-round-1"
OWNED = ("data", "buses", "keys", "logs", "heldout", "recorded", "summary.json", "dashboard.html")


class Stalled(DtcclError, RuntimeError):
    """The round cannot go on: a child died, or ``max_minutes`` passed while a stage waited."""


HEARTBEAT_S = 30.0  # how often a waiting stage says it is still waiting


def time_limit_passed(max_minutes: float | None, started: float, now: float) -> bool:
    """Whether the optional limit has passed (``None``: there is none, it never passes)."""
    return max_minutes is not None and now - started > max_minutes * 60.0


def phases(timeline: dict[str, float], end_s: float) -> dict[str, float]:
    """Seconds per phase from the timeline's marks (those that were reached, in order):
    ``setup`` (to ``started``), ``clips`` (to ``train_requested``), ``train``, ``gate``,
    ``swap``; the held-out set is built beside the clips phase (``heldout``: to ``prep_done``).
    A phase cut short ends at ``end_s``."""
    order = [
        ("setup", "started"),
        ("clips", "train_requested"),
        ("train", "trained"),
        ("gate", "gate_decided"),
        ("swap", "swapped"),
    ]
    out: dict[str, float] = {}
    at = 0.0
    for name, mark in order:
        if mark in timeline:
            out[name] = round(timeline[mark] - at, 1)
            at = timeline[mark]
        else:
            out[name] = round(end_s - at, 1)
            break
    if "started" in timeline:
        done = timeline.get("prep_done", end_s)
        out["heldout"] = round(done - timeline["started"], 1)
    return out


def say(t0: float, msg: str) -> None:
    print(f"[demo {time.monotonic() - t0:6.1f}s] {msg}", file=sys.stderr, flush=True)


def _env(values: dict[str, Any]) -> dict[str, str]:
    # The user's cache dir is theirs (the held-out set is kept there); other DTCCL_ settings
    # are the demo's own.
    keep = ("DTCCL_CACHE_DIR",)
    env = {k: v for k, v in os.environ.items() if not k.startswith("DTCCL_") or k in keep}
    for key, value in values.items():
        if value is None:
            continue
        if isinstance(value, list | tuple):
            value = ",".join(str(v) for v in value)
        env[f"DTCCL_{key.upper()}"] = str(value)
    env["OMP_NUM_THREADS"] = "1"
    env["MKL_NUM_THREADS"] = "1"
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _demo_pki(folder: Path, buses: list[str]) -> dict[str, Any]:
    """A demo-only fleet CA under ``folder`` and the identities of the router, ingest, the
    gate and each bus (made fresh each run: the CA's key lives only in the demo's folder)."""
    import shutil

    from dtccl.protocol.identity import create_ca, enroll_bus, enroll_cloud

    shutil.rmtree(folder, ignore_errors=True)
    create_ca(folder / "ca", name="dtccl DEMO ONLY fleet CA")
    ids: dict[str, Any] = {
        role: enroll_cloud(folder / "ca", folder / role, role)
        for role in ("router", "ingest", "gate")
    }
    for bus in buses:
        ids[bus] = enroll_bus(folder / "ca", folder / bus, bus, vehicle_class="ebus-12m")
    return ids


def _clean(out: Path) -> None:
    """Remove what an earlier demo run left in ``out`` (only the demo's own entries)."""
    for name in OWNED:
        p = out / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


def pipeline_values(config: DemoConfig, out: Path, key: Path) -> dict[str, Any]:
    """``PipelineSettings`` of every cloud process (as ``DTCCL_*`` variables)."""
    return {
        "data_dir": out / "data",
        "migrate_on_start": False,  # migrated once, here, before any child starts
        "model_name": MODEL,
        "auto_train": False,  # this round's request comes from the demo, once
        "train_min_clips": config.train_min_clips,
        "replay_runs": config.replay_runs,
        "seed": config.seed,
        "finetune_steps": config.finetune_steps,
        "finetune_max_epochs": config.finetune_max_epochs,
        "finetune_batch_size": config.finetune_batch_size,
        "finetune_min_triplets": config.finetune_min_triplets,
        "replay_samples": config.replay_samples,
        "replay_data_dirs": [str(out / "data" / "replay-buffer")],
        "nominal_count": config.nominal_count,
        "gate_min_gain": config.gate_min_gain,
        # The held-out disengagement set is the precomputed one; fleet clips all train
        # (a share of 1 in 1000 by the pipeline's sha256 rule, in practice none).
        "holdout_modulus": 1000,
        "holdout_clip_dirs": [str(out / "heldout")],
        "torch_threads": 1,
        "release_key": key,
        "vehicle_class": "ebus-12m",
    }


def run(config: DemoConfig) -> dict[str, Any]:
    """One round of the whole loop; returns the summary (also written to summary.json)."""
    t0 = time.monotonic()
    out = config.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    _clean(out)
    for sub in ("logs", "buses", "heldout"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    tree = Tree(out / "logs")
    state = DemoState(config, out, t0)
    with sigterm_stops_the_round():
        try:
            state.setup(tree)
            state.run_round(tree)
        except Stalled as exc:
            state.failure = str(exc)
            say(t0, f"STOPPED: {exc}")
        except Terminated as exc:
            state.failure = str(exc)
            say(t0, state.failure)
        except KeyboardInterrupt:
            state.failure = "interrupted (Ctrl-C)"
            say(t0, state.failure)
        finally:
            # A second SIGTERM during the cleanup must not cut it short.
            with contextlib.suppress(ValueError):
                if threading.current_thread() is threading.main_thread():
                    signal.signal(signal.SIGTERM, signal.SIG_IGN)
            summary = state.finish(tree)
    return summary


class DemoState:
    """The orchestrator's handles and what it saw (one demo run)."""

    def __init__(self, config: DemoConfig, out: Path, t0: float) -> None:
        self.config, self.out, self.t0 = config, out, t0
        self.waiting_since: dict[str, float] = {}  # what is awaited -> last progress line
        self.failure: str | None = None
        self.stage = "setup"
        self.router: Any = None
        self.link: Any = None
        self.monitor: Any = None
        self.updates: list[Any] = []
        self.updates_lock = threading.Lock()
        self.handles: list[Any] = []
        self.ctx: Any = None
        self.app: Any = None
        self.prep: Child | None = None
        self.prep_doc: dict[str, Any] | None = None
        self.urls: dict[str, str] = {}
        self.version: int | None = None
        self.decision: Any = None
        self.run_entry: Any = None
        self.timeline: dict[str, float] = {}

    def mark(self, what: str) -> None:
        self.timeline[what] = round(time.monotonic() - self.t0, 1)

    def log(self, msg: str) -> None:
        say(self.t0, msg)

    def check(self, tree: Tree, waiting_for: str) -> None:
        """Raise ``Stalled`` if a child died or the optional ``max_minutes`` passed; say every
        ``HEARTBEAT_S`` what the round still waits for (a slow stage is not a failure)."""
        for c in tree.children:
            if c.name != "prep" and not c.alive():
                raise Stalled(
                    f"{c.name} exited ({c.proc.returncode}) while waiting for {waiting_for}; "
                    f"its log {c.log}:\n{c.tail()}"
                )
        now = time.monotonic()
        if time_limit_passed(self.config.max_minutes, self.t0, now):
            raise Stalled(
                f"--max-minutes {self.config.max_minutes:g} reached while waiting for "
                f"{waiting_for} (stage {self.stage}); nothing had failed: run without "
                f"--max-minutes to let it finish; logs in {self.out / 'logs'}"
            )
        last = self.waiting_since.setdefault(self.stage, now)
        if now - last >= HEARTBEAT_S:
            self.waiting_since[self.stage] = now
            self.log(f"still waiting for {waiting_for} (stage {self.stage})")

    # -- setup ----------------------------------------------------------------------------------
    def setup(self, tree: Tree) -> None:
        from dtccl.planners.learned.planner import default_policy_path
        from dtccl.protocol.identity import read_roster
        from dtccl.protocol.keys import ALL_UPDATES
        from dtccl.protocol.manifest import generate_keypair
        from dtccl.protocol.router import InProcessRouter, free_port
        from services.fleet.monitor import FleetMonitor
        from services.pipeline.celery_app import create_celery
        from services.pipeline.config import PipelineSettings
        from services.pipeline.context import Context
        from services.pipeline.policies import ensure_champion
        from services.pipeline.publish import NullPublisher
        from services.registry import upgrade_database

        c, out = self.config, self.out
        key, pub = generate_keypair(out / "keys", "demo-release")
        (out / "keys" / "README.txt").write_text(
            "DEMO ONLY. This key pair was generated by `python -m services.demo` for one local "
            "demo run.\nIt signs the demo's releases and the demo buses pin its public key. "
            "Never use it for a real fleet.\n"
        )
        values = pipeline_values(c, out, key)
        settings = PipelineSettings(**values)
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        upgrade_database(settings.resolved_database_url())
        self.ctx = Context.from_settings(settings, publisher=NullPublisher())
        champion = ensure_champion(self.ctx.registry, self.ctx.store, settings)
        for bus in c.bus_ids():
            self.ctx.registry.register_bus(bus, description="demo fake bus")
        self.app = create_celery(settings)  # sends the training request (filesystem broker)
        self.log(
            f"registry + store under {settings.data_dir}; {MODEL} v{champion.version} is "
            f"the champion; demo-only key {pub.name} pinned by {c.buses} buses"
        )

        # The link runs authenticated, as a fleet's would (docs/SECURITY.md): a demo CA, an
        # identity per party, the in-process router on mutual TLS with the generated ACL.
        pki = _demo_pki(out / "pki", c.bus_ids())
        self.router = InProcessRouter(tls=pki["router"], roster=read_roster(out / "pki" / "ca"))
        self.router.start()
        self.link = self.router.link()
        self.monitor = FleetMonitor(self.link, self.ctx.registry)
        self.handles.append(self.link.subscribe(ALL_UPDATES, self._on_update))
        zenoh = self.router.endpoint
        self.log(f"zenoh router on {zenoh}")

        base = default_policy_path()
        prep = {
            "policy": str(base),
            "replay_dir": values["replay_data_dirs"][0],
            "replay_samples": c.replay_samples,
            "seed": c.seed,
            "routes": [],
            "heldout_dir": str(out / "heldout"),
            "heldout": {
                "passes": c.heldout_passes,
                "seed": c.heldout_seed,
                "kind": c.heldout_kind,
                "routes": list(c.heldout_routes),
                "replay_runs": c.heldout_replay_runs,
            },
            "logs": {},
        }
        if c.bus_source == "log":
            for i, bus in enumerate(c.bus_ids()):
                prep["logs"][bus] = {
                    "passes": c.log_passes,
                    "seed": c.seed * 1000 + 17 * (i + 1),
                    "kind": c.log_kind,
                    "routes": [c.route_of(i)],
                    "dir": str(out / "recorded" / bus),
                }
        spec = out / "logs" / "prep-spec.json"
        spec.write_text(json.dumps(prep, indent=1))
        cloud = _env({**values, "zenoh_connect": zenoh, "zenoh_tls_dir": out / "pki" / "gate"})
        self.prep = tree.start("prep", ["-m", "services.demo.prep", str(spec)], cloud)
        tree.start("worker-replay", ["-m", "services.demo.worker", "replay,augment"], cloud)
        tree.start("worker-gate", ["-m", "services.demo.worker", "train,gate"], cloud)
        ingest_port, dash_port = free_port(), free_port()
        tree.start(
            "ingest",
            ["-m", "services.pipeline", "ingest", "--zenoh", "--port", str(ingest_port)],
            {**cloud, "DTCCL_ZENOH_TLS_DIR": str(out / "pki" / "ingest")},
        )
        tree.start("dashboard", ["-m", "services.gate", "--port", str(dash_port)], cloud)
        self.urls = {
            "dashboard": f"http://127.0.0.1:{dash_port}/",
            "ingest": f"http://127.0.0.1:{ingest_port}/",
        }
        self.log(
            f"prep, 2 Celery workers (solo, filesystem broker), ingest "
            f"{self.urls['ingest']} (REST + Zenoh bridge), dashboard {self.urls['dashboard']}"
        )
        if c.bus_source == "log":  # the recorded logs must exist before a LogSource starts
            self._wait_prep(tree, "the recorded bus logs")
        for i, bus in enumerate(c.bus_ids()):
            env = _env(
                {
                    "bus_id": bus,
                    "route": c.route_of(i),
                    "vehicle_class": "ebus-12m",
                    "model_name": MODEL,
                    "zenoh_connect": zenoh,
                    "zenoh_tls_dir": out / "pki" / bus,
                    "spool_dir": out / "buses" / bus / "spool",
                    "models_dir": out / "buses" / bus / "models",
                    "trusted_keys": pub,
                    "source": c.bus_source,
                    "log_dir": out / "recorded" / bus if c.bus_source == "log" else None,
                    "scenes": c.bus_scenes,
                    "km": c.bus_km if c.bus_source == "sim" else None,
                    "seed": c.seed * 1000 + i + 1,
                    "status_period_s": c.status_period_s,
                    "resend_initial_s": 1.0,
                    "resend_max_s": 10.0,
                    "fetch_timeout_s": 60.0,
                }
            )
            tree.start(bus, ["-m", "edge_agent"], env)
        self.log(
            f"{c.buses} buses: "
            + ", ".join(f"{b} on {c.route_of(i)}" for i, b in enumerate(c.bus_ids()))
            + f" ({c.bus_source}, {c.bus_scenes}, shipped base policy)"
        )
        self.mark("started")

    def _on_update(self, sample: Any) -> None:
        from dtccl.protocol.messages import MessageError, UpdateReport, decode

        try:
            report = decode(UpdateReport, sample.payload)
        except MessageError:
            return
        with self.updates_lock:
            self.updates.append(report)

    def _wait_prep(self, tree: Tree, what: str) -> dict[str, Any]:
        assert self.prep is not None
        while self.prep_doc is None:
            if self.prep.proc.poll() is not None:
                self.prep.stop()
                if self.prep.proc.returncode != 0:
                    raise Stalled(f"prep failed ({self.prep.proc.returncode}):\n{self.prep.tail()}")
                lines = self.prep.log.read_text().strip().splitlines()
                self.prep_doc = json.loads(next(ln for ln in reversed(lines) if ln.startswith("{")))
                self.log(
                    f"prep done: held-out set {len(self.prep_doc['heldout']['files'])} "
                    f"clips ({self.prep_doc['wall_s']} s)"
                )
                self.mark("prep_done")
                break
            self.check(tree, what)
            time.sleep(0.5)
        return self.prep_doc

    # -- the round ------------------------------------------------------------------------------
    def counts(self) -> dict[str, int]:
        reg = self.ctx.registry
        out = {"clips": reg.list_clips(limit=1).total}
        for v in ("kept", "casual", "unusable", "pending"):
            out[v] = reg.list_clips(verdict=v, limit=1).total
        return out

    def fleet_line(self) -> str:
        latest = self.monitor.snapshot()[0]
        parts = []
        for b in self.config.bus_ids():
            st = latest.get(b)
            parts.append(f"{b} -" if st is None else f"{b} {st.km:.2f} km {st.events} events")
        return ", ".join(parts)

    def run_round(self, tree: Tree) -> None:
        from services.pipeline import queries
        from services.pipeline.stages.augment import ready_clips
        from services.pipeline.stages.gate import gate_decision
        from services.pipeline.task_names import TASK_TRAIN
        from services.registry import CHAMPION

        c, reg = self.config, self.ctx.registry
        self.stage, last, fleet_at = "clips", None, time.monotonic()
        while True:
            eligible, _ = ready_clips(self.ctx)
            now = self.counts()
            if time.monotonic() - fleet_at >= 30.0:
                fleet_at = time.monotonic()
                self.log("fleet: " + self.fleet_line())
            if now != last:
                self.log(
                    f"clips {now['clips']}: kept {now['kept']}, casual {now['casual']}, "
                    f"unusable {now['unusable']}, pending {now['pending']}; "
                    f"augmented and ready {len(eligible)}/{c.train_min_clips}"
                )
                last = now
                if now["clips"] and "first_clip" not in self.timeline:
                    self.mark("first_clip")
            if self.prep_doc is None and self.prep is not None and not self.prep.alive():
                self._wait_prep(tree, "the held-out set")
            if len(eligible) >= c.train_min_clips and self.prep_doc is not None:
                break
            self.check(tree, f"{c.train_min_clips} kept, augmented clips (have {len(eligible)})")
            time.sleep(1.0)
        self.app.send_task(TASK_TRAIN, args=[REQUEST_ID], kwargs={"clip_ids": eligible})
        self.mark("train_requested")
        self.log(f"training request {REQUEST_ID} on {len(eligible)} clips")
        self.stage = "train"
        while True:
            runs = queries.runs_of_request(reg, MODEL, REQUEST_ID)
            done = [r for r in runs if r.status in ("succeeded", "failed")]
            if done:
                self.run_entry = done[-1]
                break
            self.check(tree, "the training run")
            time.sleep(1.0)
        self.mark("trained")
        if self.run_entry.status == "failed":
            self.log(f"training failed: {self.run_entry.error}; the buses keep v1")
            return
        self.version = next(
            v.version
            for v in reg.list_model_versions(model_name=MODEL, limit=500).items
            if v.training_run_id == self.run_entry.id
        )
        self.log(f"trained {MODEL} v{self.version}; the gate judges it")
        self.stage = "gate"
        while (decided := gate_decision(self.ctx, self.version)) is None:
            self.check(tree, f"the gate's decision on v{self.version}")
            time.sleep(1.0)
        self.decision = decided
        self.mark("gate_decided")
        promoted = decided.alias == CHAMPION
        self.log(f"gate: {decided.reason}")
        if not promoted:
            return
        self.stage = "swap"
        want = str(self.version)
        settle = time.monotonic() + c.settle_s
        while True:
            with self.updates_lock:
                reported = {u.bus_id for u in self.updates if u.version == want}
            latest = self.monitor.snapshot()[0]
            running = {b for b, s in latest.items() if s.model_version == want}
            if all(b in reported and b in running for b in c.bus_ids()):
                break
            if time.monotonic() > settle:
                self.log(
                    f"not every bus reported v{want} within {c.settle_s:g} s: reports "
                    f"{sorted(reported)}, running {sorted(running)}"
                )
                break
            self.check(tree, f"every bus to install v{want}")
            time.sleep(0.5)
        self.mark("swapped")

    # -- the end --------------------------------------------------------------------------------
    def finish(self, tree: Tree) -> dict[str, Any]:
        page = None
        if self.urls:
            with contextlib.suppress(Exception):
                with urllib.request.urlopen(self.urls["dashboard"], timeout=10) as r:
                    page = r.read()
                (self.out / "dashboard.html").write_bytes(page)
            if page is not None:  # the saved copy carries its plot (no server behind it)
                with contextlib.suppress(Exception):
                    from services.gate.page import PLOT_URL, embed_plot

                    plot = self.urls["dashboard"].rstrip("/") + PLOT_URL
                    with urllib.request.urlopen(plot, timeout=30) as r:
                        png = r.read()
                    html = embed_plot(page.decode("utf-8"), png)
                    (self.out / "dashboard.html").write_text(html, encoding="utf-8")
        summary = self.summary(dashboard_served=page is not None)
        self.log("stopping: buses, ingest, dashboard, workers")
        codes = tree.stop_all(first=("bus-",))
        for h in self.handles:
            with contextlib.suppress(Exception):
                h.close()
        if self.monitor is not None:
            self.monitor.close()
        if self.router is not None:
            self.router.stop()  # closes the link on its session too
        if self.ctx is not None:
            self.ctx.registry.dispose()
        # uvicorn (ingest, dashboard) re-raises the SIGTERM it shut down on: -15 is its clean end
        summary["exit_codes"] = codes
        summary["killed"] = [c.name for c in tree.children if c.killed]
        summary["wall_s"] = round(time.monotonic() - self.t0, 1)
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
        return summary

    def summary(self, *, dashboard_served: bool) -> dict[str, Any]:
        from services.registry import CHAMPION

        c = self.config
        doc: dict[str, Any] = {
            "completed": self.failure is None,
            "failure": self.failure,
            "stage": self.stage,
            "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(c).items()},
            "urls": self.urls,
            "dashboard_served": dashboard_served,
            "timeline_s": self.timeline,
            "phases_s": phases(self.timeline, round(time.monotonic() - self.t0, 1)),
            "keys": {"public": str(self.out / "keys" / "demo-release.pub"), "demo_only": True},
        }
        if self.ctx is None:
            return doc
        reg = self.ctx.registry
        latest = self.monitor.snapshot()[0] if self.monitor is not None else {}
        with self.updates_lock:
            updates = list(self.updates)
        buses: list[dict[str, Any]] = []
        for b in c.bus_ids():
            s = latest.get(b)
            buses.append(
                {
                    "bus": b,
                    "route": None if s is None else s.route,
                    "model_version": None if s is None else s.model_version,
                    "policy_version": None if s is None else s.policy_version,
                    "km": None if s is None else s.km,
                    "takeovers": None if s is None else s.takeovers,
                    "events": None if s is None else s.events,
                    "clips_acked": None if s is None else s.clips_acked,
                    "updates": [
                        {"version": u.version, "outcome": u.outcome, "reason": u.reason}
                        for u in updates
                        if u.bus_id == b
                    ],
                }
            )
        doc["buses"] = buses
        doc["events"] = sum(b["events"] or 0 for b in buses)
        doc["takeovers"] = sum(b["takeovers"] or 0 for b in buses)
        doc["km"] = round(sum(b["km"] or 0.0 for b in buses), 3)
        doc["clips"] = self.counts()
        verdicts = []
        for clip in reg.list_clips(limit=500).items:
            v = clip.verdict
            verdicts.append(
                {
                    "clip": clip.id,
                    "bus": clip.bus_id,
                    "place": clip.place,
                    "verdict": None if v is None else v.verdict,
                    "reasons": None if v is None else v.reasons,
                }
            )
        doc["verdicts"] = verdicts
        doc["heldout"] = None if self.prep_doc is None else self.prep_doc["heldout"]
        if self.run_entry is not None:
            r = self.run_entry
            doc["training"] = {
                "run": r.id,
                "status": r.status,
                "error": r.error,
                "method": r.method,
                "clips": len(r.config.get("clip_ids", []) or []),
                "metrics": r.metrics,
            }
        doc["candidate_version"] = self.version
        if self.decision is not None:
            d = self.decision.decision or {}
            doc["gate"] = {
                "promoted": self.decision.alias == CHAMPION,
                "reason": self.decision.reason,
                "checks": d.get("checks"),
                "sets": {
                    k: v for k, v in (d.get("sets") or {}).items() if k != "disengagement_ids"
                },
            }
        champion = reg.get_alias(MODEL, CHAMPION)
        doc["champion"] = champion.version
        doc["promotions"] = [
            {
                "at": p.at,
                "alias": p.alias,
                "from": p.from_version,
                "to": p.to_version,
                "actor": p.actor,
                "reason": p.reason,
            }
            for p in reg.promotions(model_name=MODEL, limit=50).items
        ]
        release = self.out / "data" / "releases" / MODEL / str(self.version or 0)
        doc["release"] = str(release) if (release / "manifest.json").is_file() else None
        return doc


def render(summary: dict[str, Any]) -> str:
    """The summary as text (what ``python -m services.demo`` prints)."""
    lines = ["DTCCL embedded demo: one round of the loop", ""]
    if not summary.get("completed"):
        lines += [f"NOT COMPLETED: {summary.get('failure')}", ""]
    clips = summary.get("clips") or {}
    lines.append(
        f"fleet      {summary.get('km', 0)} km, {summary.get('takeovers', 0)} takeovers, "
        f"{summary.get('events', 0)} events, {clips.get('clips', 0)} clips in the registry"
    )
    lines.append(
        f"verdicts   kept {clips.get('kept', 0)}, casual {clips.get('casual', 0)}, "
        f"unusable {clips.get('unusable', 0)}, pending {clips.get('pending', 0)}"
    )
    h = summary.get("heldout")
    if h:
        lines.append(
            f"held out   {len(h['files'])} kept clips of {h['events']} events on "
            f"{h['scenes']} seeded base-policy hotspot passes"
        )
    t = summary.get("training")
    if t:
        lines.append(
            f"training   run {t['run']} {t['status']} on {t['clips']} clips"
            + (f": {t['error']}" if t.get("error") else "")
            + (f" -> v{summary['candidate_version']}" if summary.get("candidate_version") else "")
        )
    g = summary.get("gate")
    if g:
        lines.append(f"gate       {g['reason']}")
        for ch in g.get("checks") or ():
            cand, inc = ch.get("candidate"), ch.get("incumbent")
            fmt = lambda x: "-" if x is None else f"{x:.4f}"  # noqa: E731
            lines.append(
                f"  {'pass' if ch.get('passed') else 'FAIL'} {ch.get('name'):<26} "
                f"candidate {fmt(cand)}  incumbent {fmt(inc)}  ({ch.get('bound', '')})"
            )
    lines.append(
        f"champion   {MODEL} v{summary.get('champion')}"
        + (f", release {summary['release']}" if summary.get("release") else "")
    )
    for b in summary.get("buses") or ():
        ups = (
            ", ".join(
                f"v{u['version']} {u['outcome']}{' ' + u['reason'] if u['reason'] else ''}"
                for u in b["updates"]
            )
            or "no update"
        )
        lines.append(
            f"{b['bus']:<10} runs {MODEL}@{b['model_version']} on {b['route']}: "
            f"{b['km']} km, {b['events']} events, {b['clips_acked']} clips acked; {ups}"
        )
    urls = summary.get("urls") or {}
    lines.append(
        f"dashboard  {urls.get('dashboard', '-')} (served during the run; saved as dashboard.html)"
    )
    lines.append(f"wall time  {summary.get('wall_s')} s; summary.json and logs/ in the out dir")
    ph = summary.get("phases_s") or {}
    if ph:
        lines.append("phases     " + ", ".join(f"{k} {v:g} s" for k, v in ph.items()))
    return "\n".join(lines)


__all__ = ["MODEL", "Stalled", "phases", "pipeline_values", "render", "run", "time_limit_passed"]

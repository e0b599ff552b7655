"""``python -m services.demo.prep SPEC.json``: the demo's precomputed, seeded inputs, in a
child process (torch and the simulator stay out of the orchestrator), written before the
first training request:

- ``replay_buffer``: the pretraining replay buffer of ``L_stab`` for the base policy
  (``build_replay_data``, what the train stage would otherwise build on first use);
- ``heldout``: the gate's held-out disengagement set: hotspot passes of the base policy with
  their own seed (no bus drives them), replay-filtered; the kept clips are written as clip
  files into ``heldout_dir`` (``DTCCL_HOLDOUT_CLIP_DIRS`` of the gate);
- ``logs`` (only for ``bus_source = "log"``): per bus, the base policy's takeover clips of
  seeded hotspot passes, recorded under that bus's id, which its ``LogSource`` replays
  (a fast stand-in for driving, for the test).

Prints one JSON document (what was made) on stdout; progress on stderr.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any


def _passes(policy: Path, label: str, count: int, seed: int, kind: str, routes: list[str]):
    from dtccl.fleet.fleet import policy_version
    from dtccl.fleet.passes import drive_passes
    from dtccl.generation.generator import split_specs
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.planners.learned.planner import LearnedPlanner

    specs = split_specs(kind, count, seed, routes or None)
    return drive_passes(
        LearnedPlanner.from_checkpoint(policy),
        ExpertPlanner(),
        specs,
        policy_version(policy),
        seed=seed,
        label=label,
    )


def _write(records, folder: Path) -> list[str]:
    from dtccl.clips.writer import write_clip

    folder.mkdir(parents=True, exist_ok=True)
    return [write_clip(r, folder / f"{r.metadata.clip_id}.mcap").name for r in records]


def prepare(spec: dict[str, Any]) -> dict[str, Any]:
    from dtccl.planners.learned.planner import default_policy_path
    from services.augment.replay_filter import ReplayConfig
    from services.trainer.data import build_replay_data
    from services.trainer.round import filter_clips

    # No "policy": the shipped base policy (what `bootstrap` makes the champion), so that a
    # spec written outside the image (deploy/local/compose_round.py) need not know its path.
    policy = Path(spec["policy"]) if spec.get("policy") else default_policy_path()
    out: dict[str, Any] = {}
    t0 = time.monotonic()

    def say(msg: str) -> None:
        print(f"[prep {time.monotonic() - t0:5.1f}s] {msg}", file=sys.stderr, flush=True)

    build_replay_data(
        policy,
        Path(spec["replay_dir"]),
        spec["replay_samples"],
        spec["seed"],
        spec["routes"],
    )
    say(f"replay buffer: {spec['replay_samples']} samples")
    h = spec["heldout"]

    def build_heldout(folder: Path) -> dict[str, Any]:
        say(f"held-out set: driving {h['passes']} passes (batched), then replay-filtering")
        report = _passes(policy, "heldout", h["passes"], h["seed"], h["kind"], h["routes"])
        config = ReplayConfig(runs=h["replay_runs"])
        kept = filter_clips(report.clips, policy, config, seed=h["seed"])
        return {**report.as_dict(), "verdicts": kept.counts(), "files": _write(kept.kept, folder)}

    from dtccl.planners.learned.checkpoint import checkpoint_sha256
    from services.demo.heldout_cache import cached_heldout, code_digest, heldout_key

    key = heldout_key(checkpoint_sha256(policy), h, code_digest())
    out["heldout"] = cached_heldout(key, Path(spec["heldout_dir"]), build_heldout)
    say(
        f"held-out set: {len(out['heldout']['files'])} kept of {out['heldout']['events']} events, "
        f"{out['heldout']['scenes']} passes"
        + (f" (reused from the cache, key {key[:12]})" if out["heldout"]["cached"] else "")
    )
    logs = spec.get("logs") or {}
    out["logs"] = {}
    for bus_id, log_spec in logs.items():
        r = _passes(
            policy,
            bus_id,
            log_spec["passes"],
            log_spec["seed"],
            log_spec["kind"],
            log_spec["routes"],
        )
        out["logs"][bus_id] = {**r.as_dict(), "files": _write(r.clips, Path(log_spec["dir"]))}
        say(f"recorded log of {bus_id}: {len(r.clips)} events")
    out["wall_s"] = round(time.monotonic() - t0, 1)
    return out


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m services.demo.prep SPEC.json", file=sys.stderr)
        return 2
    import torch

    torch.set_num_threads(1)
    spec = json.loads(Path(args[0]).read_text())
    print(json.dumps(prepare(spec)))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``dtccl clips inspect | render | replay``: MCAP clips of disengagements (docs/CLIPS.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dtccl.tables import format_table
from dtccl_cli.common import UserError, emit


def cmd_clips_inspect(args: argparse.Namespace) -> int:
    from dtccl.clips import ClipError, inspect_clip

    try:
        s = inspect_clip(args.file, salvage=args.salvage)
    except ClipError as e:
        raise UserError(str(e)) from None  # names the file and the reason
    m = s.metadata
    rate = f"{1 / s.dt:.0f} Hz" if s.dt > 0 else "?"
    lines = [
        f"clip      {m.clip_id}  ({s.format_version}, {s.file_bytes:,} bytes, {s.chunks} chunks)",
        f"bus       {m.bus_id}  route {m.route}  place {m.place or '-'}  ({m.scenario_kind})",
        f"policy    {m.policy_version or '-'}  software {m.software_version}",
        f"takeover  frame {m.takeover_frame} ({m.takeover_frame * s.dt:.1f} s), "
        f"trigger {m.trigger_reason or '-'}",
        f"frames    {s.frames} of {s.declared_frames} ({s.duration_s:.1f} s at {rate}), "
        f"replay from frame {s.history_steps}",
        "status    " + ", ".join(f"{k} {v}" for k, v in s.status_counts.items()),
        f"triggers  {', '.join(s.triggers) or '-'}",
        f"salvaged  {'yes: ' + (s.problem or '') if s.salvaged else 'no'}",
        "",
        format_table(
            [["topic", "schema", "messages"]]
            + [[c.topic, c.schema, str(c.messages)] for c in s.channels]
        ),
    ]
    emit(args, s.as_dict(), "\n".join(lines))
    return 0


def cmd_clips_render(args: argparse.Namespace) -> int:
    from dtccl.clips import ClipError, read_clip, render_clip
    from dtccl.clips.reader import SalvagedClip

    try:
        record = read_clip(args.file, salvage=args.salvage)
    except ClipError as e:
        raise UserError(str(e)) from None  # names the file and the reason
    if isinstance(record, SalvagedClip):
        print(
            f"salvaged: {record.num_frames} of {record.declared_frames} frames ({record.problem})",
            file=sys.stderr,
        )
    frame = record.metadata.takeover_frame if args.frame is None else args.frame
    if not 0 <= frame < record.num_frames:
        raise UserError(f"--frame {frame} outside the clip's frames 0..{record.num_frames - 1}")
    out = render_clip(record, args.out, frame=frame)
    print(f"wrote {out}", file=sys.stderr)
    return 0


def cmd_clips_replay(args: argparse.Namespace) -> int:
    from dtccl.clips import ClipError, read_clip
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.planners.learned.planner import LearnedPlanner, default_policy_path
    from services.augment.replay_filter import ReplayConfig, replay_verdicts, unusable

    if args.runs < 1:
        raise UserError(f"--runs must be >= 1, got {args.runs}")
    records, verdicts = [], {}
    for path in args.files:
        try:
            records.append(read_clip(path))
        except ClipError as e:  # an unreadable clip is a verdict, not a crash
            verdicts[path] = unusable(Path(path).stem, str(e))
    policy = Path(args.policy) if args.policy else default_policy_path()
    planner = LearnedPlanner.from_checkpoint(policy)
    config = ReplayConfig(runs=args.runs)
    replayed = replay_verdicts(records, planner, ExpertPlanner(), config=config, seed=args.seed)
    readable = [p for p in args.files if p not in verdicts]
    verdicts.update(zip(readable, replayed, strict=True))
    docs = [{"file": p, **verdicts[p].as_dict()} for p in args.files]
    rows = [["clip", "verdict", "failed", "reasons"]]
    for d in docs:
        reasons = ", ".join(f"{k} ({v})" for k, v in d["reasons"].items()) or "-"
        rows.append([d["clip_id"], d["verdict"], f"{d['failures']}/{d['runs']}", reasons])
    text = format_table(rows) + "".join(
        f"\n{d['clip_id']}: {d['detail']}" for d in docs if d["verdict"] == "unusable"
    )
    emit(args, {"policy": str(policy), "runs": args.runs, "seed": args.seed, "clips": docs}, text)
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """``clips inspect | render | replay``."""
    p = sub.add_parser("clips", help="MCAP clips of disengagements (docs/CLIPS.md)")
    csub = p.add_subparsers(dest="clips_command", required=True)
    c = csub.add_parser("inspect", help="validate a clip and summarise it")
    c.add_argument("file", help="CLIP.mcap")
    c.add_argument("--salvage", action="store_true", help="keep the complete frames if damaged")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_clips_inspect)
    c = csub.add_parser("render", help="draw a clip's scene (default: at the takeover) to a PNG")
    c.add_argument("file", help="CLIP.mcap")
    c.add_argument("out", help="OUT.png")
    c.add_argument("--frame", type=int, default=None, help="clip frame (default: the takeover)")
    c.add_argument("--salvage", action="store_true", help="keep the complete frames if damaged")
    c.set_defaults(func=cmd_clips_render)
    c = csub.add_parser("replay", help="replay clips with the policy: planner failure or casual?")
    c.add_argument("files", nargs="+", help="CLIP.mcap ...")
    c.add_argument("--policy", default=None, help="the deployed policy (default: base policy)")
    c.add_argument("--runs", type=int, default=5, help="perturbed replays per clip")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_clips_replay)

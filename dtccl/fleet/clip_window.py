"""Cutting an event's clip out of a supervised run.

Window, with the takeover at run frame ``k`` (the first ``off`` frame of the event):

    [k - 30 - 20,  k - 30)   2 s of history: the planner's inputs at the replay start
    [k - 30,       k)        the event segment's 30 cruise frames: the replay starts here
    [k,            k + 80]   the takeover and 8 s of the human's corrective drive

so 131 frames (13 s) when the scene lasts that long; it ends with the scene otherwise (it
always holds the event's 20 off frames). Why: the cloud replays the planner closed loop from
the start of the cruise segment, with a full 2 s history for its features, long enough to see
what it would have done instead of the human (the segment plus the 8 s trajectory horizon);
and the human's drive after the takeover is an 80-step (one trajectory) imitation target at
the takeover frame.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dtccl import __version__
from dtccl.clips.record import ClipMetadata, ClipRecord, trigger_names
from dtccl.fleet.mining import DisengagementEvent, MiningRule
from dtccl.fleet.supervised import SupervisedRun

HISTORY_FRAMES = 20
AFTER_TAKEOVER_FRAMES = 80
FRAME_NS = 100_000_000  # 10 Hz
DISCRETIONARY = "discretionary"  # the trigger reason of a takeover that had none


def clip_window(
    event: DisengagementEvent,
    num_frames: int,
    rule: MiningRule | None = None,
    history: int = HISTORY_FRAMES,
    after: int = AFTER_TAKEOVER_FRAMES,
) -> tuple[int, int, int]:
    """``(start, replay_start, stop)``: the clip is run frames ``[start, stop)``."""
    rule = rule or MiningRule()
    replay_start = event.takeover - rule.min_cruise
    start = max(replay_start - history, 0)
    stop = min(event.takeover + after + 1, num_frames)
    return start, replay_start, stop


def trigger_reason(bits: int) -> str:
    names = trigger_names(int(bits))
    return "+".join(names) if names else DISCRETIONARY


def cut_clip(
    run: SupervisedRun,
    event: DisengagementEvent,
    *,
    clip_id: str,
    bus_id: str,
    policy_version: str,
    scene_start_ns: int,
    rule: MiningRule | None = None,
) -> ClipRecord:
    """The clip of ``event``; ``scene_start_ns`` is the bus clock at the run's replay start
    frame (``scenario.history_steps``)."""
    rule = rule or MiningRule()
    sc = run.scenario
    start, replay_start, stop = clip_window(event, sc.num_frames, rule)
    window = slice(start, stop)
    agents = replace(
        sc.agents,
        xy=run.agent_xy[:, window].copy(),
        yaw=run.agent_yaw[:, window].copy(),
        speed=run.agent_speed[:, window].copy(),
        valid=run.agent_valid[:, window].copy(),
    )
    scenario = replace(
        sc,
        id=clip_id,
        ego_log=run.ego[window].copy(),
        agents=agents,
        light_states=sc.light_states[:, window].copy(),
        history_steps=replay_start - start,
    )

    def clock(frame: int) -> int:
        return scene_start_ns + (frame - sc.history_steps) * FRAME_NS

    metadata = ClipMetadata(
        clip_id=clip_id,
        bus_id=bus_id,
        route=sc.route,
        network=sc.network,
        place=sc.place,
        scenario_kind=sc.kind,
        scenario_id=sc.id,
        policy_version=policy_version,
        takeover_frame=event.takeover - start,
        takeover_time_ns=clock(event.takeover),
        start_time_ns=clock(start),
        trigger_reason=trigger_reason(run.trigger[event.takeover]),
        software_version=__version__,
    )
    record = ClipRecord(
        metadata=metadata,
        scenario=scenario,
        status=run.status[window].copy(),
        trigger=run.trigger[window].copy(),
        planner_plans=run.planner_plans[window].copy(),
        human_plans=run.human_plans[window].copy(),
    )
    record.validate()
    return record


def segment_status(record: ClipRecord, rule: MiningRule | None = None) -> np.ndarray:
    """The event's 50-frame status segment as recorded."""
    rule = rule or MiningRule()
    k = record.metadata.takeover_frame
    return record.status[k - rule.min_cruise : k + rule.min_off]


__all__ = [
    "AFTER_TAKEOVER_FRAMES",
    "DISCRETIONARY",
    "HISTORY_FRAMES",
    "clip_window",
    "cut_clip",
    "segment_status",
    "trigger_reason",
]

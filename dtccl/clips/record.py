"""The in-memory clip: one disengagement event, everything needed to replay it closed loop.

This is the contract between the fleet (``dtccl.fleet``, which records events) and the clip
format (``dtccl.clips``, which writes and reads them as MCAP). Frames are 10 Hz.

Window (``T`` frames, see docs/CLIPS.md): ``scenario.history_steps`` frames of history, then
the replay start, the takeover segment's cruise part, the takeover at ``takeover_frame`` and
the human's corrective drive after it. ``scenario`` is the scene *as it happened* on the bus:
``ego_log`` holds the bus's actual states (planner-driven before the takeover, human-driven
after it), ``agents`` the tracks the traffic actually drove, ``light_states`` the signals;
``scenario.history_steps`` is the frame where a closed-loop replay starts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtccl import TRAJECTORY_STEPS
from dtccl.geometry import FloatArray
from dtccl.world.scenes.types import Scenario

CLIP_FORMAT_VERSION = "dtccl.clip/1"

# Frame-level control status at 10 Hz (the paper's ``cruise`` / ``off``).
STATUS_CRUISE, STATUS_OFF = 0, 1
STATUS_NAMES = ("cruise", "off")

# Why the safety driver took (or kept) control in a frame: a bitmask.
TRIGGER_NONE = 0
TRIGGER_TTC = 1 << 0  # predicted time-to-collision under the threshold
TRIGGER_RED_LIGHT = 1 << 1  # the plan runs a red light the bus can still stop for
TRIGGER_CLEARANCE = 1 << 2  # drivable-area / guardrail clearance under the margin
TRIGGER_STALL = 1 << 3  # the bus stalls in traffic where the expert would go
TRIGGER_NAMES = {
    TRIGGER_TTC: "ttc",
    TRIGGER_RED_LIGHT: "red_light",
    TRIGGER_CLEARANCE: "clearance",
    TRIGGER_STALL: "stall",
}


def trigger_names(bits: int) -> tuple[str, ...]:
    """Names of the reasons set in ``bits`` (empty for ``TRIGGER_NONE``)."""
    return tuple(name for bit, name in TRIGGER_NAMES.items() if bits & bit)


@dataclass(frozen=True)
class ClipMetadata:
    """Who, where and why; stored as MCAP metadata and repeated on the scene channel.

    ``takeover_frame`` indexes the clip's frames (the first ``off`` frame of the event);
    ``takeover_time_ns`` is the bus clock at that frame and ``start_time_ns`` at frame 0.
    ``trigger_reason`` joins ``trigger_names`` of the takeover frame with ``+``.
    """

    clip_id: str
    bus_id: str
    route: str
    network: str
    place: str
    scenario_kind: str
    scenario_id: str
    policy_version: str
    takeover_frame: int
    takeover_time_ns: int
    start_time_ns: int
    trigger_reason: str
    software_version: str
    format_version: str = CLIP_FORMAT_VERSION


def check_ids(m: ClipMetadata) -> None:
    """``ValueError`` unless ``clip_id`` (and ``bus_id``, if set) follow the fleet protocol's
    id rule (1-128 of ``A-Z a-z 0-9 . _ -``, starting with a letter or digit). Clip ids name
    files, Zenoh keys, URLs and HTTP headers downstream: no ``/``, no ``..`` prefix, nothing
    outside ASCII can reach them."""
    from dtccl.ids import id_problem

    problem = id_problem(m.clip_id, "clip.metadata.clip_id")
    if problem is None and m.bus_id:  # offline clips (tests, hand-made scenes) may have no bus
        problem = id_problem(m.bus_id, "clip.metadata.bus_id")
    if problem is not None:
        raise ValueError(problem)


@dataclass(frozen=True)
class ClipRecord:
    """One event. ``T = scenario.num_frames``.

    - ``status (T,)`` uint8 ``STATUS_*``; ``trigger (T,)`` uint8 ``TRIGGER_*`` bits
    - ``planner_plans (T, 80, 3)``: the learned planner's plan at each frame (it keeps
      planning in shadow mode while the human drives); NaN where none was computed
      (the history frames before the bus started recording plans)
    - ``human_plans (T, 80, 3)``: the human's (expert's) plan at each frame; after the
      takeover it is what the bus executed: the corrective action
    """

    metadata: ClipMetadata
    scenario: Scenario
    status: np.ndarray
    trigger: np.ndarray
    planner_plans: FloatArray
    human_plans: FloatArray

    @property
    def num_frames(self) -> int:
        return self.scenario.num_frames

    def executed_plans(self) -> FloatArray:
        """``(T, 80, 3)``: the plan the bus tracked from each frame to the next (the human's
        where ``status`` is off, the planner's where it is cruise). Replaying these in log-replay
        mode from frame 0 reproduces ``scenario.ego_log``."""
        off = (self.status == STATUS_OFF)[:, None, None]
        return np.where(off, self.human_plans, self.planner_plans)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field whose shape or value is wrong."""
        self.scenario.validate()
        t = self.num_frames
        for name in ("status", "trigger"):
            got = np.shape(getattr(self, name))
            if got != (t,):
                raise ValueError(f"clip.{name} has shape {got}, want ({t},)")
        for name in ("planner_plans", "human_plans"):
            got = np.shape(getattr(self, name))
            if got != (t, TRAJECTORY_STEPS, 3):
                raise ValueError(f"clip.{name} has shape {got}, want ({t}, {TRAJECTORY_STEPS}, 3)")
        if np.any(self.status > STATUS_OFF):
            raise ValueError("clip.status holds a value other than cruise (0) / off (1)")
        k = self.metadata.takeover_frame
        if not 0 <= k < t:
            raise ValueError(f"clip.metadata.takeover_frame {k} outside [0, {t})")
        if self.status[k] != STATUS_OFF:
            raise ValueError(f"clip.status[{k}] (the takeover frame) is not off")
        check_ids(self.metadata)
        if self.metadata.format_version != CLIP_FORMAT_VERSION:
            raise ValueError(
                f"clip.metadata.format_version {self.metadata.format_version!r}, "
                f"want {CLIP_FORMAT_VERSION!r}"
            )


__all__ = [
    "CLIP_FORMAT_VERSION",
    "STATUS_CRUISE",
    "STATUS_NAMES",
    "STATUS_OFF",
    "TRIGGER_CLEARANCE",
    "TRIGGER_NAMES",
    "TRIGGER_NONE",
    "TRIGGER_RED_LIGHT",
    "TRIGGER_STALL",
    "TRIGGER_TTC",
    "ClipMetadata",
    "ClipRecord",
    "check_ids",
    "trigger_names",
]

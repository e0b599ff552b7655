"""The ten one-line bugs of issue 22, put into the rules one at a time: each must make its
tests fail. ``python tests/mutation/known_bugs.py [NAME ...]`` (``make known-bugs``) applies
each bug to the working tree, runs only the tests named for it, restores the file and prints
one line per bug; it exits 1 if any bug survived. Not a pytest module: it edits the sources
it tests, so it runs alone, on a clean tree, never beside the suite."""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Bug:
    name: str
    path: str  # the source file, relative to the repository root
    old: str  # must occur exactly once
    new: str
    tests: tuple[str, ...]


BUGS = (
    Bug("mining: cruise >= 30 -> > 30", "dtccl/fleet/mining.py",
        "before.length >= rule.min_cruise", "before.length > rule.min_cruise",
        ("tests/fleet/test_mining.py",)),
    Bug("losses: normalised over the batch axis", "services/trainer/losses.py",
        "F.normalize(z, dim=-1, eps=1e-8)", "F.normalize(z, dim=0, eps=1e-8)",
        ("tests/trainer/test_losses.py",)),
    Bug("finetune: positive and negative swapped", "services/trainer/finetune.py",
        'for p in ("anchor", "positive", "negative"))',
        'for p in ("anchor", "negative", "positive"))',
        ("tests/trainer/test_finetune.py",)),
    Bug("gate: gain >= min_gain -> >", "services/gate/rules.py",
        "c - i >= config.min_gain", "c - i > config.min_gain", ("tests/gate/test_rules.py",)),
    Bug("gate: nominal drop two-sided", "services/gate/rules.py",
        "i - c <= config.max_nominal_drop", "abs(i - c) <= config.max_nominal_drop",
        ("tests/gate/test_rules.py",)),
    Bug("release: now >= expires -> >", "dtccl/protocol/release.py",
        "if now >= m.expires:", "if now > m.expires:",
        ("tests/protocol/test_release.py", "tests/protocol/test_release_bounds.py")),
    Bug("release: a short artifact passes the length check", "dtccl/protocol/release.py",
        "if len(data) != manifest.length:", "if len(data) > manifest.length:",
        ("tests/protocol/test_release.py", "tests/protocol/test_release_bounds.py")),
    Bug("ttc: the intersection rule dropped", "dtccl/metrics/time_to_collision_within_bound.py",
        "loose = ~ctx.within_lanes | ctx.in_intersection", "loose = ~ctx.within_lanes",
        ("tests/metrics",)),
    Bug("collisions: behind checked before track_stopped",
        "dtccl/metrics/no_ego_at_fault_collisions.py",
        "elif track_stopped[i]:\n            ctype = STOPPED_TRACK\n"
        "        elif behind[i]:\n            ctype = ACTIVE_REAR\n",
        "elif behind[i]:\n            ctype = ACTIVE_REAR\n"
        "        elif track_stopped[i]:\n            ctype = STOPPED_TRACK\n",
        ("tests/metrics",)),
    Bug("stats: relative_gain divides by the new value", "services/trainer/stats.py",
        "100.0 * (new - old) / old", "100.0 * (new - old) / new",
        ("tests/trainer/test_stats_columns.py",)),
)  # fmt: skip


def caught(bug: Bug) -> tuple[bool, float]:
    """Apply ``bug``, run its tests, restore the file: (did a test fail, seconds)."""
    path = ROOT / bug.path
    original = path.read_text()
    if original.count(bug.old) != 1:
        raise SystemExit(f"error: {bug.name}: the line to change is not once in {bug.path}")
    start = time.monotonic()
    try:
        path.write_text(original.replace(bug.old, bug.new))
        run = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-x", "-n", "0", "-p", "no:cacheprovider",
             *bug.tests],
            cwd=ROOT, capture_output=True, text=True,
        )  # fmt: skip
    finally:
        path.write_text(original)
    if run.returncode not in (0, 1):  # 2+: the tests could not run (an error, not a catch)
        raise SystemExit(f"error: {bug.name}: pytest exited {run.returncode}\n{run.stdout}")
    return run.returncode == 1, time.monotonic() - start


def main(argv: list[str]) -> int:
    chosen = [b for b in BUGS if not argv or any(a in b.name for a in argv)]
    if not chosen:
        print(f"error: no bug matches {argv}", file=sys.stderr)
        return 2
    survived = 0
    for bug in chosen:
        ok, seconds = caught(bug)
        survived += not ok
        print(f"{'caught  ' if ok else 'SURVIVED'} {bug.name} ({seconds:.0f} s)", flush=True)
    print(f"{len(chosen) - survived} of {len(chosen)} caught")
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

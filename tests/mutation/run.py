"""``make mutation``: mutmut over the modules that hold the rules, each with only its own
tests, bounded in time. ``python tests/mutation/run.py [MODULE ...] [--seconds N]``.

Each module runs in its own scratch folder ``out/mutation/<module>/`` (a ``pyproject.toml``
with its ``[tool.mutmut]`` section, links to the packages, mutmut's ``mutants/`` copy), so
runs never touch the working tree and one module's results do not mix with another's. A
module not in ``TARGETS``, or whose tests select no test, is an error naming it (exit 2), not
a 100 % score. Prints one line per module (killed / survived / other) and writes the
surviving mutants' names and diffs to ``out/mutation/<module>/survivors.txt``; docs/TESTING.md
lists them with a test or the reason each is equivalent."""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "out" / "mutation"
PACKAGES = ("dtccl", "dtccl_cli", "services", "edge_agent")

# The rule modules and the tests that judge them (only these run against their mutants).
TARGETS: dict[str, tuple[str, ...]] = {
    "dtccl/fleet/mining.py": ("tests/fleet/test_mining.py",),
    "dtccl/fleet/safety_driver.py": ("tests/fleet/test_safety_driver.py",),
    "dtccl/metrics/no_ego_at_fault_collisions.py": ("tests/metrics/test_metric_collisions.py",),
    "dtccl/metrics/time_to_collision_within_bound.py": (
        "tests/metrics/test_metric_collisions.py",
        "tests/metrics/test_metric_fastpaths.py",
    ),
    "dtccl/metrics/drivable_area_compliance.py": ("tests/metrics/test_metric_map.py",),
    "dtccl/metrics/driving_direction_compliance.py": ("tests/metrics/test_metric_map.py",),
    "dtccl/metrics/speed_limit_compliance.py": ("tests/metrics/test_metric_map.py",),
    "dtccl/metrics/ego_is_comfortable.py": ("tests/metrics/test_metric_comfort.py",),
    "dtccl/metrics/ego_is_making_progress.py": ("tests/metrics/test_metric_progress.py",),
    "dtccl/metrics/ego_progress_along_expert_route.py": ("tests/metrics/test_metric_progress.py",),
    "dtccl/metrics/score.py": ("tests/metrics/test_metric_score.py",),
    "services/gate/rules.py": ("tests/gate/test_rules.py",),
    "dtccl/protocol/release.py": (
        "tests/protocol/test_release.py",
        "tests/protocol/test_release_bounds.py",
    ),
    "dtccl/protocol/manifest.py": (
        "tests/protocol/test_manifest.py",
        "tests/protocol/test_release.py",
        "tests/protocol/test_release_bounds.py",
    ),
    "dtccl/protocol/keys.py": ("tests/protocol/test_keys_messages.py",),
    "dtccl/protocol/timestamp.py": ("tests/protocol/test_timestamp.py",),
    "dtccl/protocol/keyring.py": ("tests/protocol/test_keyring.py",),
    "services/trainer/stats.py": ("tests/trainer/test_stats_columns.py",),
    "services/trainer/losses.py": ("tests/trainer/test_losses.py",),
    "services/augment/replay_filter.py": ("tests/augment/test_replay_rules.py",),
}


def module_dir(module: str) -> Path:
    return OUT / module.removesuffix(".py").replace("/", ".")


def count_tests(tests: tuple[str, ...]) -> int:
    """How many tests ``tests`` select (``pytest --collect-only``); 0 if none or on error."""
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
         *tests],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    m = re.search(r"(\d+) tests? collected", run.stdout)
    return int(m.group(1)) if m and run.returncode == 0 else 0


def scratch(module: str, tests: tuple[str, ...]) -> Path:
    """The module's scratch folder: links to the packages and tests, its own pyproject."""
    d = module_dir(module)
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    for name in (*PACKAGES, "tests"):
        (d / name).symlink_to(ROOT / name, target_is_directory=True)
    # Tests read the published schemas next to the code (docs/schemas); mutmut copies only
    # the packages and tests into mutants/, so the schemas are copied too.
    (d / "docs").mkdir()
    (d / "docs" / "schemas").symlink_to(ROOT / "docs" / "schemas", target_is_directory=True)
    pytest_conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]
    conf = pytest_conf["ini_options"]
    lines = [
        "[tool.pytest.ini_options]",
        f"markers = {conf.get('markers', [])!r}",
        f"filterwarnings = {conf.get('filterwarnings', [])!r}",
        "",
        "[tool.mutmut]",
        f"source_paths = {list(PACKAGES)!r}",
        f"only_mutate = [{module!r}]",
        "also_copy = ['docs/schemas']",
        f"pytest_add_cli_args_test_selection = {list(tests)!r}",
        "pytest_add_cli_args = ['-p', 'no:cacheprovider', '-n', '0', '-q']",
        "use_git_change_detection = false",
        "",
    ]
    (d / "pyproject.toml").write_text("\n".join(lines).replace('"', "'"))
    return d


def mutmut(d: Path, args: list[str], timeout_s: float) -> tuple[int, str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "DTCCL_TORCH_THREADS": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "mutmut", *args], cwd=d, env=env, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)
        out, _ = proc.communicate()
        return 124, out
    return proc.returncode, out


def run_module(module: str, seconds: float) -> dict[str, int]:
    tests = TARGETS[module]
    d = scratch(module, tests)
    start = time.monotonic()
    rc, out = mutmut(d, ["run", "--max-children", "1"], seconds)
    (d / "run.log").write_text(out)
    if rc not in (0, 124):
        raise SystemExit(f"error: {module}: mutmut run exited {rc} (see {d / 'run.log'})")
    _, results = mutmut(d, ["results", "--all", "true"], 120)
    counts: dict[str, int] = {}
    survivors = []
    for line in results.splitlines():
        m = re.match(r"\s*(\S+__mutmut_\d+): (.+)$", line)
        if m:
            counts[m.group(2)] = counts.get(m.group(2), 0) + 1
            if m.group(2) == "survived":
                survivors.append(m.group(1))
    diffs = [mutmut(d, ["show", name], 60)[1] for name in survivors]
    (d / "survivors.txt").write_text("\n".join(diffs))
    counts["seconds"] = round(time.monotonic() - start)
    counts["timed_out"] = int(rc == 124)
    return counts


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("modules", nargs="*", help="default: every module in TARGETS")
    parser.add_argument("--seconds", type=float, default=600.0, help="per module")
    args = parser.parse_args(argv)
    modules = args.modules or list(TARGETS)
    for module in modules:
        if module not in TARGETS:
            print(f"error: {module}: no tests are selected for it (add it to TARGETS in "
                  f"{Path(__file__).relative_to(ROOT)})", file=sys.stderr)  # fmt: skip
            return 2
        if not (ROOT / module).is_file():
            print(f"error: {module}: no such file", file=sys.stderr)
            return 2
        if count_tests(TARGETS[module]) == 0:
            print(f"error: {module}: its tests {' '.join(TARGETS[module])} select no test",
                  file=sys.stderr)  # fmt: skip
            return 2
    for module in modules:
        counts = run_module(module, args.seconds)
        print(f"{module}: {counts}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

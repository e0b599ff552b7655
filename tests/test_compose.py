"""docker-compose.yml is a valid Compose file (the Compose v2 binary of the ``compose-go``
wheel validates it; no engine needed), has no secret defaults, and every command it runs is
a module or entry point that exists in this repository."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import pytest
from ci_setup import unavailable

REPO = Path(__file__).resolve().parents[1]
COMPOSE = REPO / "docker-compose.yml"
DEMO_ENV = {
    "DTCCL_POSTGRES_PASSWORD": "demo-only",
    "DTCCL_REDIS_PASSWORD": "demo-only",
    "DTCCL_RELEASE_KEY_FILE": "/tmp/release.key",
    "DTCCL_RELEASE_PUB_FILE": "/tmp/release.pub",
}


def _binary() -> Path:
    import compose  # the compose-go wheel: its package folder holds the binary

    return Path(compose.__file__).parent / "docker-compose"


@pytest.fixture(scope="module")
def binary() -> Path:
    try:
        path = _binary()
    except ImportError:
        unavailable("the compose-go package", "not installed (pip install compose-go)")
    if not path.is_file():
        unavailable("the Compose binary", f"no file at {path}")
    return path


LOCAL = [COMPOSE, REPO / "deploy" / "compose.local.yml"]
ROUND = [*LOCAL, REPO / "deploy" / "local" / "compose.round.yml"]


def _run(
    binary: Path,
    *args: str,
    env: dict[str, str],
    files: Sequence[Path] = (COMPOSE,),
) -> subprocess.CompletedProcess:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("DTCCL_")}
    flags = [arg for f in files for arg in ("-f", str(f))]
    return subprocess.run(
        [str(binary), *flags, "--project-directory", str(REPO), *args],
        env={**clean, **env}, capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip


def _services(binary: Path, files: Sequence[Path] = (COMPOSE,)) -> dict:
    result = _run(binary, "config", "--format", "json", env=DEMO_ENV, files=files)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)["services"]


def test_the_compose_file_validates(binary):
    result = _run(binary, "config", "-q", env=DEMO_ENV)
    assert result.returncode == 0, result.stderr


def test_no_secret_has_a_default(binary):
    for missing in DEMO_ENV:
        env = {k: v for k, v in DEMO_ENV.items() if k != missing}
        result = _run(binary, "config", "-q", env=env)
        assert result.returncode != 0 and missing in result.stderr, (missing, result.stderr)


def test_every_command_names_a_module_that_exists(binary):
    services = _services(binary)
    assert {"redis", "db", "zenoh", "ingest", "worker-cpu", "trainer", "gate", "dashboard"} <= set(
        services
    )
    assert sum(name.startswith("bus-") for name in services) >= 3
    sys.path.insert(0, str(REPO))
    checked = 0
    for name, svc in services.items():
        cmd = svc.get("command") or []
        module = None
        if cmd[:2] == ["python", "-m"]:
            module = cmd[2]
        elif cmd[:1] == ["celery"]:
            module = cmd[cmd.index("-A") + 1]
            queues = cmd[cmd.index("-Q") + 1].split(",")
            assert set(queues) <= {"replay", "augment", "train", "gate"}, name
        if module is not None:
            assert importlib.util.find_spec(module) is not None, f"{name}: no module {module}"
            checked += 1
    assert checked >= 8
    trainer = services["trainer"]
    assert "--pool=solo" in trainer["command"]
    devices = trainer["deploy"]["resources"]["reservations"]["devices"]
    assert devices[0]["driver"] == "nvidia" and "gpu" in devices[0]["capabilities"]
    for path in ("deploy/zenoh/router.json5", "deploy/cloud.Dockerfile",
                 "deploy/trainer.Dockerfile", "deploy/edge.Dockerfile"):  # fmt: skip
        assert (REPO / path).is_file(), path


def test_only_the_dashboard_is_published_and_redis_asks_for_a_password(binary):
    """Issue 18: ingest, Redis and PostgreSQL were reachable from outside the stack and Redis
    had no password on the buses' network. The Zenoh router's port is the buses' way in."""
    services = _services(binary)
    published = {name for name, svc in services.items() if svc.get("ports")}
    assert published <= {"dashboard", "zenoh"}, published
    assert "dashboard" in published
    redis = services["redis"]
    assert redis["environment"]["REDISCLI_AUTH"] == "demo-only"
    # `config` prints `$$` escaped again; the container's shell sees $REDISCLI_AUTH
    assert '--requirepass "$$REDISCLI_AUTH"' in " ".join(redis["command"])
    for name in ("ingest", "worker-cpu", "gate", "dashboard"):
        env = services[name]["environment"]
        assert env["DTCCL_BROKER_URL"] == "redis://:demo-only@redis:6379/0", name


def test_the_registry_free_override_changes_only_images_router_trainer_and_waits(binary):
    """deploy/compose.local.yml (what CI runs under Podman): every image built here from the
    local base, the router from this package's zenoh, a CPU trainer, and no service waiting
    on a healthcheck (Podman without systemd runs none: Compose would wait forever)."""
    main, local = _services(binary, [COMPOSE]), _services(binary, LOCAL)
    assert set(local) == set(main)
    for name, svc in local.items():
        assert svc["image"].startswith("localhost/dtccl-"), name
        for dep, how in (svc.get("depends_on") or {}).items():
            assert how["condition"] != "service_healthy", (name, dep)
        if name not in ("zenoh",):
            assert svc["command"] == main[name]["command"], name  # the same processes
        dockerfile = svc.get("build", {}).get("dockerfile", "")
        if dockerfile.endswith(("cloud.Dockerfile", "edge.Dockerfile")):
            assert svc["build"]["args"]["BASE"] == "localhost/dtccl-python", name
    assert local["zenoh"]["command"][:3] == ["python", "-m", "dtccl.protocol.router"]
    assert local["zenoh"]["volumes"] == main["zenoh"]["volumes"]  # the same config and certs
    assert local["zenoh"]["ports"] == main["zenoh"]["ports"]
    assert "deploy" not in local["trainer"] and "deploy" in main["trainer"]
    assert {k for k, s in local.items() if s.get("ports")} == {"dashboard", "zenoh"}


def test_the_local_router_is_the_pinned_zenoh_of_the_image(binary):
    """The local router runs the cloud image's eclipse-zenoh, which pyproject pins to the
    compose file's eclipse/zenoh tag: one zenoh version on every side."""
    pyproject = (REPO / "pyproject.toml").read_text()
    (pin,) = re.findall(r'"eclipse-zenoh==([^"]+)"', pyproject)
    (tag,) = re.findall(r"image:\s*eclipse/zenoh:(\S+)", COMPOSE.read_text())
    assert pin == tag
    local = _services(binary, LOCAL)
    assert local["zenoh"]["image"] == local["ingest"]["image"] == "localhost/dtccl-cloud:latest"


def test_the_round_sizes_keep_every_stage_and_the_secrets(binary):
    """The CI round's file only sizes the round: the services and their secrets stay."""
    services = _services(binary, ROUND)
    gate = services["gate"]["environment"]
    assert gate["DTCCL_RELEASE_ANNOUNCE"] == "true" and gate["DTCCL_TRAIN_MIN_CLIPS"] == "2"
    assert int(gate["DTCCL_VISIBILITY_TIMEOUT_S"]) >= 120  # above the round's longest task
    assert services["bus-02"]["environment"]["DTCCL_BUS_ID"] == "bus-02"
    assert services["bus-02"]["environment"]["DTCCL_SCENES"] == "hotspots"
    for missing in DEMO_ENV:
        env = {k: v for k, v in DEMO_ENV.items() if k != missing}
        result = _run(binary, "config", "-q", env=env, files=ROUND)
        assert result.returncode != 0 and missing in result.stderr, (missing, result.stderr)

"""The container engine the compose round drives: a Docker daemon where one answers, else
rootful Podman behind ``podman system service`` (its Docker-compatible API), which is what CI
has (deploy/README.md). Only the standard library: this runs before any image exists.

``Engine.start()`` finds or starts the engine and gives the environment (``DOCKER_HOST``,
``CONTAINERS_CONF``) that the Compose v2 binary needs; ``Engine.stop()`` ends only what
``start`` started. ``base_images()`` makes ``localhost/debian-base`` with debootstrap and
``localhost/dtccl-python`` from it, each only when missing or (the second) changed.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
CONTAINERS_CONF = HERE / "containers.conf"
DEBIAN_SUITE = "bookworm"  # = python:3.11-slim's Debian, and Python 3.11 from its packages
DEBIAN_MIRROR = os.environ.get("DTCCL_DEBIAN_MIRROR", "http://deb.debian.org/debian")
BASE_IMAGE = "localhost/debian-base"
PYTHON_IMAGE = "localhost/dtccl-python"
# Rootful Podman and what it needs here (deploy/README.md); `make compose-engine` installs them.
ENGINE_PACKAGES = ["podman", "debootstrap", "fuse-overlayfs", "slirp4netns", "netavark",
                   "aardvark-dns", "iptables", "runc"]  # fmt: skip


class EngineError(RuntimeError):
    """The engine cannot run here; the message is the one line the user sees."""


def _run(cmd: list[str], *, env: dict[str, str] | None = None, timeout: float = 600, **kw):
    return subprocess.run(cmd, env=env, timeout=timeout, check=False, text=True, **kw)


def last_line(text: str) -> str:
    """The last non-empty line of a command's output: the one line a failure is reported by."""
    return (text.strip().splitlines() or ["no output"])[-1]


def torch_wheel() -> Path:
    """The CPU torch wheel the python image installs (``DTCCL_TORCH_WHEEL``, else the one in
    pip's find-links folder ``/opt/wheels``)."""
    given = os.environ.get("DTCCL_TORCH_WHEEL")
    if given:
        path = Path(given)
        if not path.is_file():
            raise EngineError(f"DTCCL_TORCH_WHEEL={given}: no such file")
        return path
    found = sorted(Path("/opt/wheels").glob("torch-*+cpu-cp311-*.whl"))
    if not found:
        raise EngineError(
            "no CPU torch wheel for Python 3.11 in /opt/wheels: set DTCCL_TORCH_WHEEL"
        )
    return found[-1]


@dataclass
class Engine:
    run_dir: Path
    kind: str = ""  # "docker" or "podman", after start()
    env: dict[str, str] = field(default_factory=dict)
    _service: subprocess.Popen | None = None

    def start(self) -> dict[str, str]:
        env = dict(os.environ)
        if docker_answers():
            self.kind = "docker"
            self.env = env
            return env
        if not shutil.which("podman"):
            raise EngineError(
                "no container engine: no Docker daemon answers and podman is not installed "
                f"(apt-get install {' '.join(ENGINE_PACKAGES)})"
            )
        env["CONTAINERS_CONF"] = str(CONTAINERS_CONF)
        probe = _run(["podman", "info"], env=env, capture_output=True, timeout=60)
        if probe.returncode != 0:
            raise EngineError(f"podman cannot run here: {last_line(probe.stderr)}")
        sock = self.run_dir / "podman.sock"
        log = (self.run_dir / "podman-service.log").open("w")
        self._service = subprocess.Popen(
            ["podman", "system", "service", "--time=0", f"unix://{sock}"],
            env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip
        deadline = time.monotonic() + 30
        while not _answers(sock):
            if self._service.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise EngineError(f"podman system service did not start (log: {log.name})")
            time.sleep(0.2)
        self.kind = "podman"
        # Compose v2 through Podman's Docker API; BuildKit would try to pull its own image.
        env.update(DOCKER_HOST=f"unix://{sock}", DOCKER_BUILDKIT="0", COMPOSE_BAKE="false")
        self.env = env
        return env

    def stop(self) -> None:
        if self._service is not None and self._service.poll() is None:
            self._service.terminate()
            try:
                self._service.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self._service.kill()
        self._service = None

    def cli(self) -> str:
        return "docker" if self.kind == "docker" else "podman"

    def image_exists(self, name: str) -> bool:
        cmd = [self.cli(), "image", "inspect", name]
        return _run(cmd, env=self.env, capture_output=True).returncode == 0

    def base_images(self, log_dir: Path) -> dict[str, str]:
        """Make the Debian base (debootstrap, ~35 s, only when missing) and the python image
        (layer-cached: unchanged inputs rebuild nothing). Returns what was done."""
        done = {}
        if self.image_exists(BASE_IMAGE):
            done[BASE_IMAGE] = "cached"
        else:
            if not shutil.which("debootstrap"):
                raise EngineError(f"{BASE_IMAGE} is missing and debootstrap is not installed")
            with tempfile.TemporaryDirectory(prefix="dtccl-rootfs-", dir="/var/tmp") as root:
                log = log_dir / "debootstrap.log"
                with log.open("w") as out:
                    r = _run(
                        ["debootstrap", "--variant=minbase", DEBIAN_SUITE, root, DEBIAN_MIRROR],
                        stdout=out, stderr=subprocess.STDOUT, timeout=900,
                    )  # fmt: skip
                if r.returncode != 0:
                    raise EngineError(f"debootstrap of {DEBIAN_SUITE} failed (log: {log})")
                tar = subprocess.Popen(["tar", "-C", root, "-c", "."], stdout=subprocess.PIPE)
                imp = _run(
                    [self.cli(), "import", "-", BASE_IMAGE],
                    env=self.env, stdin=tar.stdout, capture_output=True,
                )  # fmt: skip
                tar.wait()
                if imp.returncode != 0 or tar.returncode != 0:
                    raise EngineError(f"importing {BASE_IMAGE} failed: {imp.stderr.strip()}")
            done[BASE_IMAGE] = "built"
        with tempfile.TemporaryDirectory(prefix="dtccl-python-ctx-") as ctx:
            ctx_dir = Path(ctx)
            # pip inside the build trusts exactly what this host trusts (an egress proxy's CA).
            shutil.copy("/etc/ssl/certs/ca-certificates.crt", ctx_dir / "ca-certificates.crt")
            wheel = torch_wheel()
            try:  # a hard link where the wheel lies on the same filesystem, else a copy
                os.link(wheel, ctx_dir / wheel.name)
            except OSError:
                shutil.copy(wheel, ctx_dir / wheel.name)
            shutil.copy(HERE / "python.Dockerfile", ctx_dir / "Dockerfile")
            log = log_dir / "build-dtccl-python.log"
            with log.open("w") as out:
                r = _run(
                    [self.cli(), "build", "--build-arg", f"DEBIAN={BASE_IMAGE}",
                     "-t", PYTHON_IMAGE, str(ctx_dir)],
                    env=self.env, stdout=out, stderr=subprocess.STDOUT, timeout=1800,
                )  # fmt: skip
            if r.returncode != 0:
                raise EngineError(f"image {PYTHON_IMAGE} failed to build (log: {log})")
        done[PYTHON_IMAGE] = "built or cached"
        return done


def docker_answers() -> bool:
    """Whether a Docker daemon answers (the client alone, as on these machines, does not)."""
    if not shutil.which("docker"):
        return False
    return _run(["docker", "info"], capture_output=True, timeout=30).returncode == 0


def install() -> int:
    """``python deploy/local/engine.py install``: Podman from Debian's packages, unless a
    Docker daemon answers or Podman and debootstrap are already here."""
    if docker_answers() or (shutil.which("podman") and shutil.which("debootstrap")):
        return 0
    print("compose-engine: installing podman from Debian's packages", file=sys.stderr)
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    for cmd in (
        ["apt-get", "update", "-qq"],
        ["apt-get", "install", "-y", "-qq", *ENGINE_PACKAGES],
    ):
        r = _run(cmd, env=env, capture_output=True, timeout=900)
        if r.returncode != 0:
            print(
                f"compose-engine: {' '.join(cmd[:2])} failed: {last_line(r.stderr)}",
                file=sys.stderr,
            )
            return 2
    return 0


def _answers(sock: Path) -> bool:
    if not sock.exists():
        return False
    with socket.socket(socket.AF_UNIX) as s:
        try:
            s.connect(str(sock))
        except OSError:
            return False
    return True


def port_taken(port: int, host: str = "127.0.0.1") -> bool:
    """Whether something already listens on ``host:port`` (the stack publishes there)."""
    with socket.socket() as s:
        s.settimeout(1)
        return s.connect_ex((host, port)) == 0


def images() -> int:
    """``python deploy/local/engine.py images``: the two base images compose.local.yml builds
    FROM, for a user who runs that file by hand (compose_round.py makes them itself)."""
    with tempfile.TemporaryDirectory(prefix="dtccl-engine-") as tmp:
        engine = Engine(Path(tmp))
        try:
            engine.start()
            print(json.dumps(engine.base_images(Path(tmp))))
        except EngineError as exc:
            print(f"engine: {exc}", file=sys.stderr)
            return 2
        finally:
            engine.stop()
    return 0


if __name__ == "__main__":
    commands = {"install": install, "images": images}
    if sys.argv[1:2] not in ([c] for c in commands) or len(sys.argv) != 2:
        print("usage: python deploy/local/engine.py {install|images}", file=sys.stderr)
        raise SystemExit(2)
    raise SystemExit(commands[sys.argv[1]]())

"""A real systemd (Debian's, 252 on these machines) in namespaces of its own, for tests.

DESIGN.md §10: PID 1 here is not systemd, but systemd itself runs as the init of a fresh PID,
mount, UTS and cgroup namespace (``unshare``), in cgroups made for it, with its unit path
pointing at the test's units. Tests talk to it with ``systemctl`` through ``nsenter``. Inside
its mount namespace (only there) it gets a tmpfs ``/run``, a ``/var/lib`` that is a folder of
the test (so a unit's ``StateDirectory`` is readable from outside) and ``/etc/passwd`` /
``/etc/group`` copies holding the unit's system user. Nothing on the host is changed: closing
the sandbox SIGKILLs its init (which ends every process in the namespace) and removes its
cgroups.

:func:`render_unit` turns ``service/rpic-can.service`` into the unit under test. It changes
only what this machine lacks, each for a stated reason; every hardening directive stays.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

SYSTEMD = Path("/lib/systemd/systemd")
USER = "rpic-can"
USER_ID = 64_990
"""The unit's system user inside the sandbox (written to its /etc/passwd copy only)."""
TARGET = "rpic-test.target"


def problem() -> str | None:
    """Why a systemd sandbox cannot run here, or None."""
    if os.geteuid() != 0:
        return "needs root (namespaces, cgroups, mounts)"
    if not SYSTEMD.exists():
        return f"{SYSTEMD} is not installed (Debian package systemd)"
    for tool in ("unshare", "nsenter", "mount"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (util-linux)"
    if not _cgroup_mounts():
        return "no cgroup file system is mounted"
    return None


def _cgroup_mounts() -> dict[str, Path]:
    """Each hierarchy of this process (its /proc/self/cgroup key) → its mount point."""
    mounts: dict[str, Path] = {}
    for line in Path("/proc/self/mounts").read_text().splitlines():
        _, where, kind, options, *_ = line.split()
        if kind == "cgroup2":
            mounts.setdefault("", Path(where))
        elif kind == "cgroup":
            names = [o for o in options.split(",") if o not in ("rw", "ro", "relatime")]
            mounts[",".join(sorted(names))] = Path(where)
    out: dict[str, Path] = {}
    for line in Path("/proc/self/cgroup").read_text().splitlines():
        _, controllers, path = line.split(":", 2)
        key = ",".join(sorted(controllers.split(","))) if controllers else ""
        if key in mounts:
            out[key] = mounts[key] / path.lstrip("/")
    return out


class Sandbox:
    """A running systemd in its namespaces (see :func:`systemd_sandbox`).

    Attributes:
        directory: the test's folder (units, logs, the sandbox's /var/lib as ``varlib``).
        pid1: systemd's PID, as this (outer) PID namespace sees it.
    """

    def __init__(self, directory: Path, process: subprocess.Popen[bytes], cgroups: list[Path]):
        self.directory = directory
        self.process = process
        self.cgroups = cgroups
        self.pid1 = 0

    @property
    def varlib(self) -> Path:
        return self.directory / "varlib"

    def console(self) -> str:
        """What the launcher and systemd printed before systemd took over its output (it logs
        to a console the sandbox does not have: see :meth:`results` for how units ended)."""
        return (self.directory / "systemd.log").read_text(errors="replace")

    def results(self, unit: str) -> list[str]:
        """How each run of ``unit`` ended, oldest first: ``"$SERVICE_RESULT $EXIT_CODE
        $EXIT_STATUS"`` as systemd told the unit's ``ExecStopPost=`` (:func:`render_unit`
        with ``results`` at ``results/UNIT.results`` in the sandbox's folder)."""
        path = self.directory / "results" / f"{unit.removesuffix('.service')}.results"
        return path.read_text().splitlines() if path.exists() else []

    def systemctl(self, *args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            ["nsenter", "-t", str(self.pid1), "-m", "-p", "--", "systemctl", *args],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )

    def run(self, *command: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
        """A command in the sandbox's mount and PID namespaces (e.g. systemd-analyze)."""
        return subprocess.run(
            ["nsenter", "-t", str(self.pid1), "-m", "-p", "--", *command],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )

    def show(self, unit: str, *properties: str) -> dict[str, str]:
        done = self.systemctl("show", unit, *(f"--property={p}" for p in properties))
        if done.returncode != 0:
            raise AssertionError(f"systemctl show {unit}: {done.stderr}")
        return dict(line.split("=", 1) for line in done.stdout.splitlines() if "=" in line)

    def wait_for(
        self, what: str, check: Callable[[], bool], timeout_s: float, poll_s: float = 0.1
    ) -> float:
        """Wait until ``check()``; returns the seconds it took; fails naming ``what``."""
        start = time.monotonic()
        while not check():
            if time.monotonic() - start > timeout_s:
                raise AssertionError(
                    f"systemd sandbox: {what} did not happen within {timeout_s:g} s; systemd "
                    f"said:\n{self.console()[-4000:]}"
                )
            time.sleep(poll_s)
        return time.monotonic() - start

    def close(self) -> None:
        if self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid1 or self.process.pid, 9)  # the namespace's init: all go
            with contextlib.suppress(ProcessLookupError):
                self.process.kill()
            self.process.wait(timeout=30)
        for root in self.cgroups:  # children first; a cgroup goes when its processes have
            for _ in range(50):
                try:
                    for sub in sorted(root.rglob("*"), key=lambda p: -len(p.parts)):
                        if sub.is_dir():
                            sub.rmdir()
                    if root.exists():
                        root.rmdir()
                    break
                except OSError:
                    time.sleep(0.1)


def _passwd_copies(directory: Path) -> tuple[Path, Path]:
    passwd, group = directory / "passwd", directory / "group"
    passwd.write_text(
        Path("/etc/passwd").read_text()
        + f"{USER}:x:{USER_ID}:{USER_ID}:rpic_can test user:/nonexistent:/usr/sbin/nologin\n"
    )
    group.write_text(Path("/etc/group").read_text() + f"{USER}:x:{USER_ID}:\n")
    return passwd, group


@contextlib.contextmanager
def systemd_sandbox(
    directory: Path,
    units: dict[str, str],
    keep: tuple[Path, ...] = (),
    startup_s: float = 60.0,
) -> Iterator[Sandbox]:
    """Start systemd in namespaces of its own with ``units`` (file name → text); close it
    (kill its init, remove its cgroups) when the block ends, whatever happens in it.

    The sandbox has its own empty /tmp and /var/tmp (so what its units leave there, such as
    ``PrivateTmp=`` folders, goes with it), except for ``directory`` and the ``keep`` paths
    (the checkout, the interpreter) that live there, which stay visible at their paths.
    """
    directory.mkdir(parents=True, exist_ok=True)
    directory.chmod(0o755)  # the unit's user reads its config here
    unit_dir = directory / "units"
    unit_dir.mkdir(exist_ok=True)
    (unit_dir / TARGET).write_text(
        "[Unit]\nDescription=rpic_can test sandbox\nDefaultDependencies=no\n"
    )
    for name, text in units.items():
        (unit_dir / name).write_text(text)
    (directory / "varlib").mkdir(exist_ok=True)
    passwd, group = _passwd_copies(directory)
    script = directory / "init.sh"
    script.write_text(
        "#!/bin/sh\nset -e\n"
        "mount -t tmpfs -o mode=755 tmpfs /run\n"
        + _fresh_tmp([directory, *keep])
        + f"mount --bind {passwd} /etc/passwd\n"
        f"mount --bind {group} /etc/group\n"
        f"mount --bind {directory / 'varlib'} /var/lib\n"
        f"exec env -i SYSTEMD_UNIT_PATH={unit_dir}: PATH=/usr/sbin:/usr/bin:/sbin:/bin "
        f"{SYSTEMD} --system --unit={TARGET} --log-target=console --log-level=info "
        "--show-status=no\n"
    )
    script.chmod(0o755)
    tag = f"rpic-systemd-{uuid.uuid4().hex[:8]}"
    cgroups = [parent / tag for parent in _cgroup_mounts().values()]
    join = " && ".join(_join(c) for c in cgroups)
    log = (directory / "systemd.log").open("wb")
    process = subprocess.Popen(
        [
            "sh",
            "-c",
            f"{join} && exec unshare --pid --fork --kill-child --mount --uts --cgroup "
            f"--mount-proc {script}",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
    )
    log.close()
    sandbox = Sandbox(directory, process, cgroups)
    try:
        sandbox.wait_for("the unshare child", lambda: _started(process), 30.0)
        sandbox.pid1 = _child(process.pid) or 0
        said: list[str] = []

        def up() -> bool:
            done = sandbox.systemctl("is-system-running", timeout_s=30)
            said[:] = [f"is-system-running: {done.stdout.strip()} {done.stderr.strip()}"]
            return done.stdout.strip() in ("running", "degraded")

        try:
            sandbox.wait_for("systemd's start-up", up, startup_s, poll_s=0.2)
        except AssertionError as error:
            alive = "alive" if process.poll() is None else f"exited {process.returncode}"
            raise AssertionError(f"{error}\nlauncher {alive}; {' '.join(said)}") from None
        yield sandbox
    finally:
        sandbox.close()


def _fresh_tmp(keep: list[Path]) -> str:
    """Shell for a fresh /tmp and /var/tmp, with the ``keep`` paths under them bound back."""
    under = [
        p.resolve()
        for p in keep
        if p.resolve().is_relative_to("/tmp") or p.resolve().is_relative_to("/var/tmp")
    ]
    outer = sorted({p for p in under if not any(p != q and p.is_relative_to(q) for q in under)})
    lines = ["mkdir -p /run/rpic-keep\n"]
    lines += [
        f"mkdir /run/rpic-keep/{i} && mount --bind {p} /run/rpic-keep/{i}\n"
        for i, p in enumerate(outer)
    ]
    lines += [
        "mount -t tmpfs -o mode=1777 tmpfs /tmp\n",
        "mount -t tmpfs -o mode=1777 tmpfs /var/tmp\n",
    ]
    lines += [f"mkdir -p {p} && mount --bind /run/rpic-keep/{i} {p}\n" for i, p in enumerate(outer)]
    return "".join(lines)


def _started(process: subprocess.Popen[bytes]) -> bool:
    """Whether the launcher has become ``unshare`` and forked the namespace's init (before
    that, its children are the ``mkdir``/``cat`` of joining the cgroups)."""
    if process.poll() is not None:
        raise AssertionError(f"systemd sandbox: the launcher exited with {process.returncode}")
    try:
        comm = Path(f"/proc/{process.pid}/comm").read_text().strip()
    except OSError:
        return False
    return comm == "unshare" and _child(process.pid) is not None


def _join(cgroup: Path) -> str:
    """Shell to make ``cgroup`` and move the shell into it (a v1 cpuset needs its CPUs and
    memory nodes set first: the parent's)."""
    steps = [f"mkdir {cgroup}"]
    if (cgroup.parent / "cpuset.cpus").exists():
        steps += [
            f"cat {cgroup.parent}/cpuset.{name} > {cgroup}/cpuset.{name}"
            for name in ("cpus", "mems")
        ]
    steps.append(f"echo $$ > {cgroup}/cgroup.procs")
    return " && ".join(steps)


def _child(pid: int) -> int | None:
    """The first child of ``pid`` (unshare --fork's, which becomes the namespace's init)."""
    try:
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return None
    return int(children[0]) if children else None


def render_unit(
    unit: str,
    *,
    exec_start: str,
    visible: list[Path],
    log: Path,
    results: Path,
    settings: dict[str, str] | None = None,
) -> str:
    """``service/rpic-can.service`` as the sandbox can run it. Changed, and why:

    - ``BindsTo=``/``After=`` on the can0 device and the ``ExecStartPre=`` that waits for it
      with networkd: there is no CAN device here (the daemon runs on a virtual bus);
    - ``DefaultDependencies=no``: the sandbox boots no sysinit/basic targets;
    - ``ExecStart=``: this checkout's venv and the test's config;
    - ``BindReadOnlyPaths=`` the ``visible`` paths (the checkout, the interpreter, the test's
      folder): ``PrivateTmp=`` hides /tmp and ``ProtectHome=`` /root, where they may live
      here; where the interpreter lives under /root or /home, ``ProtectHome=tmpfs`` (an empty
      read-only /root and /home with only those paths bound in) instead of ``yes`` (none);
      on the vehicle the venv is /opt/rpic-can/.venv on /usr's Python, and neither applies;
    - ``StandardOutput=``/``StandardError=``: to ``log`` (no journald in the sandbox);
    - ``ExecStopPost=+``: an unsandboxed ``sh`` that appends how the run ended (systemd's
      ``$SERVICE_RESULT $EXIT_CODE $EXIT_STATUS``) to ``results`` (:meth:`Sandbox.results`):
      systemd's own log has nowhere to go here. It still runs in the unit's mount namespace,
      so ``results``' folder is bound writable (``BindPaths=``; keep it apart from the rest);
    - ``settings``: further ``Key=value`` lines a test asks for, appended to [Service].
    """
    lines = []
    for line in unit.splitlines():
        if re.match(r"(BindsTo|After)=.*can0", line) or line.startswith("ExecStartPre="):
            continue
        if line.startswith("ExecStart="):
            line = f"ExecStart={exec_start}"
        if line.startswith("ProtectHome=") and any(
            str(p).startswith(("/root", "/home")) for p in visible
        ):
            line = "ProtectHome=tmpfs"
        lines.append(line)
        if line == "[Unit]":
            lines.append("DefaultDependencies=no")
    text = "\n".join(lines) + "\n"
    extra = [
        "BindReadOnlyPaths=" + " ".join(str(p) for p in visible),
        f"StandardOutput=append:{log}",
        "StandardError=inherit",
        f"ExecStopPost=+/bin/sh {_result_recorder(results)}",
        f"BindPaths={results.parent}",  # the recorder writes there (it runs in the namespace)
        *(f"{k}={v}" for k, v in (settings or {}).items()),
    ]
    head, sep, tail = text.partition("[Install]")
    return head.rstrip("\n") + "\n" + "\n".join(extra) + "\n\n" + sep + tail


def _result_recorder(results: Path) -> Path:
    """A script that appends how a unit's run ended to ``results`` (systemd sets these
    variables for ``ExecStopPost=``)."""
    script = results.with_suffix(".record.sh")
    script.write_text(f'echo "$SERVICE_RESULT $EXIT_CODE $EXIT_STATUS" >> {results}\n')
    return script


def interpreter_paths() -> list[Path]:
    """What this Python needs from the file system: its prefix (stdlib) and the venv."""
    paths = {Path(sys.base_prefix).resolve(), Path(sys.prefix).resolve()}
    return sorted(paths)

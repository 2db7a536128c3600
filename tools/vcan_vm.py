#!/usr/bin/env python3
"""Run a command beside a real SocketCAN ``vcan0``, in a small VM when the host kernel has no CAN.

    python3 tools/vcan_vm.py check [--setup]     can the host itself provide vcan0?
    python3 tools/vcan_vm.py prepare [--refresh] fetch and unpack the guest kernel into the cache
    python3 tools/vcan_vm.py run [options] -- COMMAND...
                                                 boot ONE VM, bring up vcan0, run COMMAND in the
                                                 repository directory, relay its output, exit
                                                 with its exit code

How it works (see docs/vcan-vm.md): the Debian kernel package that ``linux-image-amd64`` depends on
is fetched with ``apt-get download``, unpacked with ``dpkg-deb -x`` into the cache directory
(default ``/var/cache/rpic_can/vm``, override with ``RPIC_CAN_VM_CACHE``) and its modules indexed
with ``depmod``. ``vng`` (virtme-ng) boots that kernel under QEMU with the host's root file system
shared read-only over 9p, so the project's own ``.venv`` runs unchanged in the guest. The guest
runs a small shell script that loads ``vcan``, creates the interfaces, runs the command with its
output going to a file in a run directory shared writable with the guest (``--rwdir``), and
finally writes the command's exit code there. The host relays that file while the VM runs and
takes the exit code from it: vng's own exit status is not used, it is unreliable without KVM.

Exit codes of ``run`` (besides the guest command's own, which is passed through; 126 when the
guest cannot enter the repository directory, 127 when the command is not found):

    120  assets or host tools unavailable (kernel package, qemu, vng, ...): nothing was booted
    121  the VM stopped before the guest script started (boot failure)
    122  the guest booted but could not bring up the vcan interface(s)
    123  the guest script had not started within --boot-timeout seconds (boot hang)
    124  the guest command had not finished within --timeout seconds (counted from boot)
    125  the guest command started but no exit code came back (the VM died under it)

Every run ends with one line on stderr starting ``vcan_vm:`` that states which case it was, so a
guest command that itself exits with one of these numbers can still be told apart.
``check`` exits 0 when the host has (or, with ``--setup``, now has) an up ``vcan0``, else 1.
``prepare`` exits 0 when the assets are ready, else 120.

Only the Python standard library is used.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import fcntl
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import BinaryIO, TextIO

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CACHE_DIR = Path("/var/cache/rpic_can/vm")
CACHE_ENV = "RPIC_CAN_VM_CACHE"
KERNEL_PACKAGE_ENV = "RPIC_CAN_VM_KERNEL_PACKAGE"
KVM_ENV = "RPIC_CAN_VM_KVM"
META_PACKAGE = "linux-image-amd64"
STAMP_NAME = "assets.json"

EXIT_ASSETS = 120
EXIT_BOOT_FAILED = 121
EXIT_VCAN_FAILED = 122
EXIT_BOOT_TIMEOUT = 123
EXIT_COMMAND_TIMEOUT = 124
EXIT_NO_RESULT = 125

ARTIFACTS_ENV = "RPIC_CAN_HIL_ARTIFACTS"
"""Set in the guest to a shared writable directory whose contents come back to the host."""

# Environment variables copied into the guest when set on the host (besides those set explicitly).
PASSED_ENV = (
    "CI",
    "HOME",
    "LANG",
    "LC_ALL",
    "TERM",
    "TZ",
    "PYTEST_ADDOPTS",
    "RPIC_CAN_VCAN_CHANNEL",
    "HYPOTHESIS_PROFILE",
)


# Tools that want a writable cache directory get one on the guest's /tmp (root fs is read-only).
GUEST_WRITABLE_DIRS = {
    "MPLCONFIGDIR": "matplotlib",
    "XDG_CACHE_HOME": "cache",
    "HYPOTHESIS_STORAGE_DIRECTORY": "hypothesis",
}


class VmError(Exception):
    """A failure of the VM harness itself, carrying the exit code that reports it."""

    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code


@dataclasses.dataclass(frozen=True)
class KernelAssets:
    """A guest kernel unpacked in the cache: image, module tree root and version string."""

    package: str
    kernel_version: str
    vmlinuz: Path
    root: Path

    def to_json(self) -> str:
        return json.dumps(
            {
                "package": self.package,
                "kernel_version": self.kernel_version,
                "vmlinuz": str(self.vmlinuz),
                "root": str(self.root),
            },
            indent=2,
        )

    @staticmethod
    def from_json(text: str) -> KernelAssets:
        data = json.loads(text)
        return KernelAssets(
            package=str(data["package"]),
            kernel_version=str(data["kernel_version"]),
            vmlinuz=Path(data["vmlinuz"]),
            root=Path(data["root"]),
        )

    def is_complete(self) -> bool:
        """True when the image and the indexed vcan module are still on disk."""
        moddir = self.root / "lib" / "modules" / self.kernel_version
        return (
            self.vmlinuz.is_file()
            and (moddir / "modules.dep").is_file()
            and _find_module(moddir, "vcan") is not None
        )


def _log(message: str) -> None:
    print(f"vcan_vm: {message}", file=sys.stderr, flush=True)


def cache_dir() -> Path:
    """The asset cache directory: ``$RPIC_CAN_VM_CACHE`` or ``/var/cache/rpic_can/vm``."""
    value = os.environ.get(CACHE_ENV, "").strip()
    return Path(value) if value else DEFAULT_CACHE_DIR


def _find_module(moddir: Path, name: str) -> Path | None:
    for suffix in (".ko", ".ko.xz", ".ko.zst", ".ko.gz"):
        found = next(moddir.rglob(f"{name}{suffix}"), None)
        if found is not None:
            return found
    return None


def _require_tool(name: str, package: str) -> str:
    path = shutil.which(name)
    if path is None:
        raise VmError(
            f"'{name}' not found on PATH (Debian package {package}); run .ci/install-vm-deps",
            EXIT_ASSETS,
        )
    return path


def _run_checked(cmd: Sequence[str], cwd: Path | None = None) -> str:
    try:
        proc = subprocess.run(list(cmd), cwd=cwd, capture_output=True, text=True, check=False)
    except FileNotFoundError:
        raise VmError(
            f"'{cmd[0]}' not found on PATH; run .ci/install-vm-deps", EXIT_ASSETS
        ) from None
    if proc.returncode != 0:
        raise VmError(
            f"'{' '.join(cmd)}' failed with exit code {proc.returncode}: "
            f"{(proc.stderr or proc.stdout).strip()[-2000:]}",
            EXIT_ASSETS,
        )
    return proc.stdout


def resolve_kernel_package() -> str:
    """The kernel package to use: ``$RPIC_CAN_VM_KERNEL_PACKAGE`` or the meta package's target."""
    override = os.environ.get(KERNEL_PACKAGE_ENV, "").strip()
    if override:
        return override
    _require_tool("apt-cache", "apt")
    out = _run_checked(["apt-cache", "depends", META_PACKAGE])
    for line in out.splitlines():
        key, _, value = line.strip().partition(":")
        if key == "Depends" and value.strip().startswith("linux-image-"):
            return value.strip()
    raise VmError(
        f"'apt-cache depends {META_PACKAGE}' names no linux-image-* dependency; "
        f"set {KERNEL_PACKAGE_ENV} to a kernel package name (output was: {out.strip()!r})",
        EXIT_ASSETS,
    )


@contextlib.contextmanager
def _locked(directory: Path) -> Iterator[None]:
    directory.mkdir(parents=True, exist_ok=True)
    with (directory / ".lock").open("w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def prepare_assets(directory: Path, refresh: bool = False) -> KernelAssets:
    """Return the cached guest kernel, downloading, unpacking and indexing it if needed.

    A complete cache is re-used without touching the package registry unless ``refresh`` is set.
    Raises VmError (exit code 120) naming the step that failed.
    """
    stamp = directory / STAMP_NAME
    with _locked(directory):
        if stamp.is_file() and not refresh:
            try:
                assets = KernelAssets.from_json(stamp.read_text())
            except (ValueError, KeyError) as exc:
                _log(f"ignoring unreadable {stamp}: {exc}")
            else:
                if assets.is_complete():
                    return assets
                _log(f"cache {directory} is incomplete; preparing it again")
        for tool, package in (("apt-get", "apt"), ("dpkg-deb", "dpkg"), ("depmod", "kmod")):
            _require_tool(tool, package)
        package = resolve_kernel_package()
        started = time.monotonic()
        download = Path(tempfile.mkdtemp(prefix="download-", dir=directory))
        try:
            # _apt cannot write into a root-only 0700 temp directory; let it, to avoid a warning.
            download.chmod(0o755)
            _log(f"downloading {package} ...")
            _run_checked(["apt-get", "download", package], cwd=download)
            debs = sorted(download.glob("*.deb"))
            if len(debs) != 1:
                raise VmError(
                    f"expected one .deb after 'apt-get download {package}', found {debs}",
                    EXIT_ASSETS,
                )
            target = directory / package
            staging = Path(tempfile.mkdtemp(prefix="unpack-", dir=directory))
            _log(f"unpacking {debs[0].name} ...")
            _run_checked(["dpkg-deb", "-x", str(debs[0]), str(staging)])
            versions = sorted(p.name for p in (staging / "lib" / "modules").glob("*"))
            if len(versions) != 1:
                raise VmError(
                    f"{package} should hold one /lib/modules/<version>, found {versions}",
                    EXIT_ASSETS,
                )
            kver = versions[0]
            _run_checked(["depmod", "-b", str(staging), kver])
            if target.exists():
                shutil.rmtree(target)
            staging.rename(target)
        finally:
            shutil.rmtree(download, ignore_errors=True)
            for leftover in directory.glob("unpack-*"):
                shutil.rmtree(leftover, ignore_errors=True)
        assets = KernelAssets(
            package=package,
            kernel_version=kver,
            vmlinuz=target / "boot" / f"vmlinuz-{kver}",
            root=target,
        )
        if not assets.is_complete():
            raise VmError(
                f"{package} unpacked to {target} lacks vmlinuz-{kver} or the vcan module",
                EXIT_ASSETS,
            )
        stamp.write_text(assets.to_json() + "\n")
        _log(f"assets ready in {time.monotonic() - started:.1f} s: {assets.vmlinuz}")
        return assets


def host_has_vcan(channel: str) -> bool:
    """True when the host has a network interface ``channel`` that is administratively up."""
    flags = Path("/sys/class/net") / channel / "flags"
    try:
        return bool(int(flags.read_text().strip(), 16) & 0x1)  # IFF_UP
    except (OSError, ValueError):
        return False


def host_setup_vcan(channel: str) -> bool:
    """Try to create and bring up ``channel`` as a vcan on the host; True when it is up after."""
    if host_has_vcan(channel):
        return True
    if shutil.which("ip") is None:
        return False
    if shutil.which("modprobe") is not None:  # absent on a minimal machine: try ip alone
        subprocess.run(["modprobe", "vcan"], capture_output=True, check=False)
    if not (Path("/sys/class/net") / channel).exists():
        subprocess.run(
            ["ip", "link", "add", "dev", channel, "type", "vcan"], capture_output=True, check=False
        )
    subprocess.run(["ip", "link", "set", "up", channel], capture_output=True, check=False)
    return host_has_vcan(channel)


def find_vng() -> Path:
    """vng from the repository's .venv, else from PATH; VmError (120) when there is none."""
    candidate = REPO_ROOT / ".venv" / "bin" / "vng"
    if candidate.is_file():
        return candidate
    found = shutil.which("vng")
    if found is None:
        raise VmError(
            "vng (virtme-ng) not found in .venv/bin or on PATH; install the 'test' extra "
            "(pip install -e '.[test]')",
            EXIT_ASSETS,
        )
    return Path(found)


def guest_environment(repo: Path, vng_dir: Path) -> dict[str, str]:
    """The environment the guest command sees: essentials from the host plus read-only-fs fixes."""
    env = {name: os.environ[name] for name in PASSED_ENV if name in os.environ}
    env.setdefault("HOME", "/root")
    host_path = os.environ.get("PATH", "/usr/local/bin:/usr/bin:/bin")
    venv_bin = repo / ".venv" / "bin"
    parts = [str(venv_bin), str(vng_dir), *host_path.split(os.pathsep), "/usr/sbin", "/sbin"]
    env["PATH"] = os.pathsep.join(dict.fromkeys(p for p in parts if p))
    # The guest's root file system is the host's, read-only (with tmpfs overlays on /tmp etc.).
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    for key, sub in GUEST_WRITABLE_DIRS.items():
        env[key] = f"/tmp/rpic_can-guest/{sub}"  # the guest's /tmp is a writable tmpfs overlay
    env["RPIC_CAN_IN_VM"] = "1"
    return env


SYSCTL_CONF = Path("service/60-rpic-can.conf")
"""The vehicle computer's kernel settings, applied in the guest before the command runs."""


def sysctl_settings(path: Path) -> list[tuple[str, str]]:
    """The ``key = value`` lines of a sysctl.d file (comments and blank lines left out).

    Raises:
        OSError: the file cannot be read.
        ValueError: a line that is neither, naming the file and the line.
    """
    settings = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.strip()
        if not text or text.startswith(("#", ";")):
            continue
        key, sep, value = (part.strip() for part in text.partition("="))
        if not sep or not key or not value or not all(c.isalnum() or c in "._-" for c in key):
            raise ValueError(f"{path}:{number}: not a sysctl 'key = value' line: {line!r}")
        settings.append((key, value))
    return settings


def guest_script(
    run_dir: Path, repo: Path, command: Sequence[str], env: dict[str, str], channels: Sequence[str]
) -> str:
    """The POSIX shell script the guest runs: vcan up, the command, its exit code to run_dir."""
    q = shlex.quote
    r = q(str(run_dir))
    lines = [
        "#!/bin/sh",
        f"R={r}",
        'date +%s.%N > "$R/booted.tmp" && mv "$R/booted.tmp" "$R/booted"',
        "(",
        "  set -e",
        "  modprobe -a vcan can-raw",
        "  modprobe can-bcm || echo 'can-bcm not loaded (cyclic send unavailable)'",
        # The vehicle computer's kernel settings (service/README.md step 3): the daemon's
        # socket gets the receive queue it asks for, as on a configured car. Written to
        # /proc/sys as `sysctl -p` would (procps is not on every host whose root the guest is).
        *(
            f"  echo {q(value)} > {q('/proc/sys/' + key.replace('.', '/'))}"
            for key, value in sysctl_settings(repo / SYSCTL_CONF)
        ),
    ]
    for ch in channels:
        lines.append(f"  ip link add dev {q(ch)} type vcan")
        # CAN FD's MTU (72): the secured profile's frames are FD; classic frames pass as before.
        lines.append(f"  ip link set dev {q(ch)} mtu 72")
        lines.append(f"  ip link set up {q(ch)}")
    lines += [
        "  ip -details link show type vcan",
        ') > "$R/vcan.log" 2>&1',
        "rc=$?",
        'if [ "$rc" -ne 0 ]; then echo "$rc" > "$R/vcan_failed"; sync; exit 0; fi',
        'date +%s.%N > "$R/vcan_ready"',
        "mkdir -p " + " ".join(q(env[k]) for k in GUEST_WRITABLE_DIRS if k in env),
        f"cd {q(str(repo))} || {{ echo 'guest: cannot cd to {repo}' > \"$R/output.log\";"
        ' echo 126 > "$R/exit_code"; exit 0; }',
        "env -i \\",
    ]
    lines += [f"  {q(f'{key}={value}')} \\" for key, value in sorted(env.items())]
    lines += [
        f"  {' '.join(q(c) for c in command)} \\",
        '  > "$R/output.log" 2>&1 < /dev/null',
        "rc=$?",
        'echo "$rc" > "$R/exit_code.tmp" && mv "$R/exit_code.tmp" "$R/exit_code"',
        "sync",
    ]
    return "\n".join(lines) + "\n"


class _Relay(threading.Thread):
    """Copies a growing file to an output stream until told to stop, then drains it."""

    def __init__(self, path: Path, out: BinaryIO) -> None:
        super().__init__(daemon=True)
        self._path = path
        self._out = out
        self._stop_event = threading.Event()

    def stop(self) -> None:
        self._stop_event.set()
        self.join()

    def run(self) -> None:
        handle: BinaryIO | None = None
        try:
            while True:
                stopping = self._stop_event.is_set()
                if handle is None and self._path.exists():
                    handle = self._path.open("rb")
                if handle is not None:
                    chunk = handle.read(65536)
                    while chunk:
                        self._out.write(chunk)
                        self._out.flush()
                        chunk = handle.read(65536)
                if stopping:
                    return
                self._stop_event.wait(0.2)
        finally:
            if handle is not None:
                handle.close()


def _stop_process_group(proc: subprocess.Popen[bytes]) -> None:
    """End the vng process group this harness started (by its id), politely then firmly."""
    if proc.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)


def _tail(path: Path, lines: int = 40) -> str:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return f"({path} missing)"
    return "\n".join(text.splitlines()[-lines:])


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """How to boot the VM: limits in seconds, memory as QEMU understands it (``1G``)."""

    boot_timeout_s: float
    timeout_s: float
    memory: str
    cpus: int
    kvm: bool
    channels: tuple[str, ...]
    keep: bool
    artifacts: Path | None = None
    """Where to copy what the guest wrote under ``$RPIC_CAN_HIL_ARTIFACTS`` (None: discard)."""


def run_in_vm(command: Sequence[str], assets: KernelAssets, options: RunOptions) -> int:
    """Boot one VM, run ``command`` in the repository directory, return the exit code to report."""
    if not command:
        raise ValueError("command: empty; give the command after '--'")
    if options.boot_timeout_s <= 0 or options.timeout_s <= 0:
        raise ValueError("boot_timeout_s and timeout_s must be positive seconds")
    vng = find_vng()
    _require_tool("qemu-system-x86_64", "qemu-system-x86")
    _require_tool("busybox", "busybox-static")
    _require_tool("file", "file")
    if options.kvm and not os.access("/dev/kvm", os.R_OK | os.W_OK):
        raise VmError("--kvm asked for but /dev/kvm is not usable", EXIT_ASSETS)

    run_dir = Path(tempfile.mkdtemp(prefix="vcan_vm-run-"))
    run_dir.chmod(0o755)
    env = guest_environment(REPO_ROOT, vng.parent)
    if options.artifacts is not None:
        (run_dir / "artifacts").mkdir()
        env[ARTIFACTS_ENV] = str(run_dir / "artifacts")
    script = guest_script(run_dir, REPO_ROOT, command, env, options.channels)
    (run_dir / "guest.sh").write_text(script)
    console = run_dir / "console.log"
    vng_cmd = [
        str(vng),
        "--run",
        str(assets.vmlinuz),
        "--force-9p",
        "--memory",
        options.memory,
        "--cpus",
        str(options.cpus),
        "--rwdir",
        str(run_dir),
        # The guest mounts tmpfs over /var/cache (and /var/log, /var/tmp, ...), hiding the
        # default cache: share the kernel tree explicitly so its modules stay reachable.
        "--rodir",
        str(assets.root),
        "--cwd",
        str(REPO_ROOT),
        "--verbose",  # kernel and init messages go to the console log, for boot diagnostics
        "--exec",
        f"sh {shlex.quote(str(run_dir / 'guest.sh'))}",
    ]
    if not options.kvm:
        vng_cmd.insert(3, "--disable-kvm")
    host_env = dict(os.environ)
    host_env["PATH"] = os.pathsep.join([str(vng.parent), host_env.get("PATH", "/usr/bin:/bin")])
    started = time.monotonic()
    mode = "KVM" if options.kvm else "software emulation"
    _log(f"booting {assets.kernel_version} ({mode}, {options.memory}, {options.cpus} vCPUs)")
    relay = _Relay(run_dir / "output.log", sys.stdout.buffer)
    with console.open("wb") as console_out:
        proc = subprocess.Popen(
            vng_cmd,
            stdin=subprocess.DEVNULL,
            stdout=console_out,
            stderr=subprocess.STDOUT,
            env=host_env,
            cwd=REPO_ROOT,
            start_new_session=True,
        )
    relay.start()
    outcome: int | None = None
    seen: dict[str, float] = {}  # marker file -> host seconds since start when first seen
    try:
        while True:
            elapsed = time.monotonic() - started
            for marker in ("booted", "vcan_ready", "exit_code"):
                if marker not in seen and (run_dir / marker).exists():
                    seen[marker] = elapsed
            if (run_dir / "exit_code").exists():
                break
            if proc.poll() is not None:
                time.sleep(0.5)  # let 9p writes that raced the power-off settle
                if not (run_dir / "exit_code").exists():
                    break
            if not (run_dir / "booted").exists() and elapsed > options.boot_timeout_s:
                outcome = EXIT_BOOT_TIMEOUT
                break
            if "booted" in seen and elapsed - seen["booted"] > options.timeout_s:
                outcome = EXIT_COMMAND_TIMEOUT
                break
            time.sleep(0.2)
        if outcome is None and (run_dir / "exit_code").exists():
            try:
                proc.wait(timeout=60)  # the guest powers off by itself after the script
            except subprocess.TimeoutExpired:
                _log("guest did not power off within 60 s after the command; stopping it")
    finally:
        _stop_process_group(proc)
        relay.stop()
    total_s = time.monotonic() - started
    booted = (run_dir / "booted").exists()
    timings = [f"total {total_s:.1f} s"]
    if "booted" in seen:
        timings.append(f"boot {seen['booted']:.1f} s")
    if "vcan_ready" in seen and "exit_code" in seen:
        timings.append(f"command {seen['exit_code'] - seen['vcan_ready']:.1f} s")
    summary = ", ".join(timings)
    try:
        if outcome == EXIT_BOOT_TIMEOUT:
            _log(f"BOOT TIMEOUT: guest script not started after {options.boot_timeout_s:.0f} s")
            _log(f"console tail:\n{_tail(console)}")
            return EXIT_BOOT_TIMEOUT
        if outcome == EXIT_COMMAND_TIMEOUT:
            _log(f"COMMAND TIMEOUT: not finished {options.timeout_s:.0f} s after boot ({summary})")
            _log(f"its output so far was relayed above; console tail:\n{_tail(console, 10)}")
            return EXIT_COMMAND_TIMEOUT
        if not booted:
            _log(f"BOOT FAILURE: the VM stopped (vng exit {proc.returncode}) before the guest")
            _log(f"script started; console tail:\n{_tail(console)}")
            return EXIT_BOOT_FAILED
        if (run_dir / "vcan_failed").exists():
            _log(f"VCAN FAILURE: could not bring up {', '.join(options.channels)}:")
            _log(_tail(run_dir / "vcan.log"))
            return EXIT_VCAN_FAILED
        code_path = run_dir / "exit_code"
        if not code_path.exists():
            _log(f"NO RESULT: the guest command started but no exit code came back ({summary})")
            _log(f"console tail:\n{_tail(console)}")
            return EXIT_NO_RESULT
        code = int(code_path.read_text().strip())
        _log(f"guest command exited with {code} ({summary})")
        return code
    finally:
        if options.artifacts is not None and (run_dir / "artifacts").is_dir():
            shutil.copytree(run_dir / "artifacts", options.artifacts, dirs_exist_ok=True)
            _log(f"guest artifacts copied to {options.artifacts}")
        if options.keep:
            _log(f"run directory kept: {run_dir}")
        else:
            shutil.rmtree(run_dir, ignore_errors=True)


def _positive_float(text: str) -> float:
    value = float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text!r}")
    return value


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vcan_vm.py",
        description="Real SocketCAN vcan for the test suite, in a VM when the host has none.",
        epilog=(
            "exit codes of run: the guest command's own, or 120 assets/tools unavailable, "
            "121 boot failure, 122 vcan setup failed, 123 boot timeout, 124 command timeout, "
            "125 no result came back"
        ),
    )
    sub = parser.add_subparsers(dest="action", required=True)
    check = sub.add_parser("check", help="exit 0 when the host itself has an up vcan interface")
    check.add_argument("--channel", default="vcan0")
    check.add_argument("--setup", action="store_true", help="try to create it on the host first")
    prep = sub.add_parser("prepare", help="only fetch/unpack/index the guest kernel")
    prep.add_argument("--refresh", action="store_true", help="ignore a complete cache")
    run = sub.add_parser("run", help="boot one VM with vcan0 and run COMMAND in it")
    run.add_argument("--boot-timeout", type=_positive_float, default=240.0, metavar="SECONDS")
    run.add_argument("--timeout", type=_positive_float, default=1500.0, metavar="SECONDS")
    run.add_argument("--memory", default="1G")
    run.add_argument("--cpus", type=int, default=2)
    run.add_argument(
        "--kvm",
        action="store_true",
        default=os.environ.get(KVM_ENV, "") == "1",
        help=f"use KVM (opt-in; also {KVM_ENV}=1); the default is software emulation",
    )
    run.add_argument(
        "--channel",
        dest="channels",
        action="append",
        help="vcan interface(s) to create in the guest (repeatable; default vcan0)",
    )
    run.add_argument("--keep", action="store_true", help="keep the run directory for inspection")
    run.add_argument(
        "--artifacts",
        type=Path,
        help=f"copy what the guest command writes under ${ARTIFACTS_ENV} to this directory",
    )
    run.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND [ARGS...]")
    return parser


def main(argv: Sequence[str] | None = None, stdout: TextIO = sys.stdout) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.action == "check":
            ok = host_setup_vcan(args.channel) if args.setup else host_has_vcan(args.channel)
            verdict = "host has an up" if ok else "host has no up"
            print(f"{verdict} {args.channel}{'' if ok else ': the VM is needed'}", file=stdout)
            return 0 if ok else 1
        try:
            assets = prepare_assets(cache_dir(), refresh=getattr(args, "refresh", False))
        except OSError as exc:
            raise VmError(
                f"cache {cache_dir()} (set {CACHE_ENV} to move it): {exc}", EXIT_ASSETS
            ) from exc
        if args.action == "prepare":
            print(assets.to_json(), file=stdout)
            return 0
        command = list(args.command)
        if command and command[0] == "--":
            command = command[1:]
        if not command:
            _parser().error("run: give the command after '--'")
        options = RunOptions(
            boot_timeout_s=args.boot_timeout,
            timeout_s=args.timeout,
            memory=args.memory,
            cpus=args.cpus,
            kvm=args.kvm,
            channels=tuple(args.channels or ["vcan0"]),
            keep=args.keep,
            artifacts=args.artifacts,
        )
        return run_in_vm(command, assets, options)
    except VmError as exc:
        _log(f"ASSETS/TOOLS UNAVAILABLE: {exc}")
        return exc.exit_code


if __name__ == "__main__":
    sys.exit(main())

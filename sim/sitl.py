"""ArduPilot Rover SITL, the real autopilot firmware, as a process beside the companion.

Unmodified SITL listens on every network interface, so it is only ever started inside a
private network namespace that has nothing but its own loopback
(:func:`require_private_network`); :func:`reexec_in_private_network` puts the current
command into one (``unshare -n``, or ``unshare -rn`` for a user that is not root).

The firmware comes from ``$PADDYPILOT_SITL`` (the ``ardurover`` binary or its folder) or
from ``../shared/sitl`` beside the project; its folder also holds ArduPilot's default
parameter files ``rover.parm`` and ``motorboat.parm`` (wind 3 m/s and waves).

Ports of instance 0: SERIAL0 = ``tcp:127.0.0.1:5760`` (the companion's, as a TELEM port
on a boat), SERIAL1 = 5762 and SERIAL2 = 5763 (a ground station's).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

#: Environment variable naming the SITL binary (or its folder).
SITL_ENV = "PADDYPILOT_SITL"
#: Set in the environment of a command re-executed inside its own network namespace.
NETNS_ENV = "PADDYPILOT_PRIVATE_NETNS"
BINARY_NAME = "ardurover"
#: Where the project's shared material sits: beside the project root.
SHARED_SITL = Path(__file__).resolve().parents[1].parent / "shared" / "sitl"
#: TCP port of SERIALn of instance 0 (instance I adds 10 * I).
SERIAL_PORTS = {0: 5760, 1: 5762, 2: 5763}
#: Home of the simulated boat: a paddy near Hangzhou (lat, lon, alt m, heading deg).
DEFAULT_HOME = "30.2672,120.1903,5,0"


class SitlUnavailable(RuntimeError):
    """The SITL binary is not there (tests skip with this reason)."""


def parse_sim_params(items: Sequence[str]) -> dict[str, float]:
    """``SIM_NAME=VALUE`` strings (``--sitl-param``) as a parameter dict: the simulated
    world's parameters only, never the vehicle's. ValueError says which item is wrong."""
    params: dict[str, float] = {}
    for item in items:
        name, _, value = item.partition("=")
        if not name.startswith("SIM_") or not value:
            raise ValueError(f"--sitl-param takes SIM_NAME=VALUE (the simulated world, "
                             f"never the vehicle's settings), got {item!r}")
        try:
            params[name] = float(value)
        except ValueError:
            raise ValueError(f"--sitl-param {item!r}: not a number") from None
    return params


def find_sitl() -> Path:
    """The ``ardurover`` SITL binary: ``$PADDYPILOT_SITL`` or ``../shared/sitl``.

    Raises
    ------
    SitlUnavailable
        With where it looked, when there is no executable binary.
    """
    given = os.environ.get(SITL_ENV)
    candidates = [Path(given)] if given else [SHARED_SITL]
    for c in candidates:
        path = c / BINARY_NAME if c.is_dir() else c
        if path.is_file() and os.access(path, os.X_OK):
            return path
    where = f"${SITL_ENV}={given}" if given else str(SHARED_SITL)
    raise SitlUnavailable(f"no ArduPilot Rover SITL binary '{BINARY_NAME}' at {where} "
                          f"(set {SITL_ENV} to it)")


def network_interfaces() -> list[str]:
    """Names of the network interfaces of this process's network namespace.

    ``/proc/self/net/dev`` follows the namespace (``/sys/class/net`` does not)."""
    lines = Path("/proc/self/net/dev").read_text().splitlines()[2:]
    return [ln.split(":", 1)[0].strip() for ln in lines if ":" in ln]


def require_private_network() -> None:
    """Refuse to go on unless this process sees no network but its loopback."""
    others = [n for n in network_interfaces() if n != "lo"]
    if others:
        raise RuntimeError(
            "ArduPilot SITL listens on all interfaces; it is started only inside a private "
            f"network namespace, and this one has {', '.join(others)}. Run the command as "
            "unshare -n bash -c 'ip link set lo up && exec COMMAND' (or let paddypilot do it)")


def reexec_in_private_network(argv: Sequence[str] | None = None) -> None:
    """Replace this process by the same command inside a new network namespace with only
    its loopback up (``unshare -n``; ``unshare -rn`` when not root). Returns at once if
    this process already runs in such a namespace.

    Raises
    ------
    RuntimeError
        If ``unshare`` is not there or the kernel refuses the namespace.
    """
    if not [n for n in network_interfaces() if n != "lo"]:
        _loopback_up()
        return
    if os.environ.get(NETNS_ENV):
        raise RuntimeError("re-executed in a private network namespace, yet it has other "
                           "interfaces")
    unshare = shutil.which("unshare")
    if unshare is None:
        raise RuntimeError("'unshare' (util-linux) is needed to start SITL in a private "
                           "network namespace")
    flags = "-n" if os.geteuid() == 0 else "-rn"
    probe = subprocess.run([unshare, flags, "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        raise RuntimeError(f"cannot make a private network namespace ({unshare} {flags}): "
                           f"{probe.stderr.strip()}")
    args = list(sys.argv if argv is None else argv)
    os.environ[NETNS_ENV] = "1"
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(unshare, [unshare, flags, sys.executable, *(_python_args(args))])


def _python_args(argv: Sequence[str]) -> list[str]:
    """argv of this interpreter's command as ``python ...`` arguments."""
    if argv and argv[0].endswith("__main__.py"):
        return ["-m", "paddypilot", *argv[1:]]
    if argv and Path(argv[0]).name == "paddypilot":
        return ["-m", "paddypilot", *argv[1:]]
    return list(argv)


def _loopback_up() -> None:
    """Bring ``lo`` up (a new namespace starts with it down; up again is harmless)."""
    ip = shutil.which("ip") or "/usr/sbin/ip"
    r = subprocess.run([ip, "link", "set", "lo", "up"], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"cannot bring up the loopback of the private network: {r.stderr}")


@dataclass(frozen=True)
class SitlConfig:
    """How to start the firmware.

    Attributes
    ----------
    binary : Path or None
        The SITL binary; None = :func:`find_sitl`.
    model : str
        SITL physics model (``motorboat``: ArduPilot's boat with a rudder and a motor).
    default_files : tuple of str
        Parameter files beside the binary, ArduPilot's own defaults for the model.
    params : mapping of str to float
        More parameters, written to an extra ``.parm`` file after the defaults (the
        simulated world, such as ``SIM_TIDE_SPEED``, and what the README's field setup
        tells an operator to set).
    speedup : float
        SITL's ``--speedup``: simulated seconds per wall second.
    instance : int
        ``-I``: ports are 5760 + 10 * instance.
    home : str
        ``lat,lon,alt,heading`` of the start.
    serial0 : str or None
        SERIAL0 on a serial device instead of TCP 5760: ``--serial0 uart:PATH:BAUD``
        (e.g. the autopilot's end of a :class:`sim.serial_pair.SerialPair`).
    """

    binary: Path | None = None
    model: str = "motorboat"
    default_files: tuple[str, ...] = ("rover.parm", "motorboat.parm")
    params: Mapping[str, float] = field(default_factory=dict)
    speedup: float = 1.0
    instance: int = 0
    home: str = DEFAULT_HOME
    serial0: str | None = None

    def port(self, serial: int = 0) -> int:
        return SERIAL_PORTS[serial] + 10 * self.instance



def end_process_group(p: subprocess.Popen[bytes] | None, grace_s: float) -> None:
    """End a simulator started in a session of its own: SIGTERM and ``grace_s`` to go,
    then SIGKILL (at once with no grace: a power cut)."""
    if p is None or p.poll() is not None:
        return
    try:
        if grace_s > 0:
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(grace_s)
            return
    except (ProcessLookupError, subprocess.TimeoutExpired):
        pass
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    p.wait(5)

class SitlProcess:
    """ArduPilot SITL as a child process, in a scratch folder of its own.

    Use as a context manager; :attr:`connection` is the companion's connection string
    (SERIAL0), :meth:`connection_for` another serial port's.

    Raises
    ------
    SitlUnavailable
        When there is no binary.
    RuntimeError
        Outside a private network namespace, or when SITL does not open its port.
    """

    def __init__(self, config: SitlConfig | None = None, workdir: Path | None = None) -> None:
        self.config = config or SitlConfig()
        self.binary = self.config.binary or find_sitl()
        self.workdir = workdir
        self._own_workdir = workdir is None
        self.process: subprocess.Popen[bytes] | None = None
        self.started_s: float | None = None

    @property
    def connection(self) -> str:
        return self.connection_for(0)

    def connection_for(self, serial: int) -> str:
        if serial == 0 and self.config.serial0 is not None:
            raise ValueError(f"SERIAL0 is {self.config.serial0}: the companion opens the "
                             "other end of that line")
        return f"tcp:127.0.0.1:{self.config.port(serial)}"

    @property
    def log_path(self) -> Path | None:
        return None if self.workdir is None else self.workdir / "sitl.log"

    def start(self, timeout_s: float = 20.0, home: str | None = None) -> SitlProcess:
        """Start the firmware (at ``home``, ``lat,lon,alt,heading``, instead of the
        configured one, for a restart where the vehicle is)."""
        require_private_network()
        c = self.config
        if self.workdir is None:
            self.workdir = Path(tempfile.mkdtemp(prefix="paddypilot-sitl-"))
        self.workdir.mkdir(parents=True, exist_ok=True)
        defaults = [str(self.binary.parent / f) for f in c.default_files]
        if c.params:
            extra = self.workdir / "extra.parm"
            extra.write_text("".join(f"{k} {v:g}\n" for k, v in c.params.items()))
            defaults.append(str(extra))
        cmd = [str(self.binary), "--model", c.model, "--speedup", f"{c.speedup:g}",
               f"-I{c.instance}", "-w", "--home", home or c.home,
               "--defaults", ",".join(defaults)]
        if c.serial0 is not None:
            cmd += ["--serial0", c.serial0]
        assert self.log_path is not None
        with open(self.log_path, "ab") as log:
            self.process = subprocess.Popen(cmd, cwd=self.workdir, stdout=log,
                                            stderr=subprocess.STDOUT,
                                            start_new_session=True)
        self.started_s = time.monotonic()
        # SERIAL1's TCP port opens in any case (SERIAL0's only when it is not a device).
        self._wait_for_port(c.port(0 if c.serial0 is None else 1), timeout_s)
        return self

    def _wait_for_port(self, port: int, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            assert self.process is not None
            if self.process.poll() is not None:
                raise RuntimeError(f"SITL exited with {self.process.returncode}: "
                                   f"{self._log_tail()}")
            try:
                # SITL's TCP serial port takes one client and then waits for it: do not
                # connect to probe; look for the listening socket instead.
                if _listening(port):
                    return
            except OSError:
                pass
            time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"SITL did not open tcp:127.0.0.1:{port} within {timeout_s:.0f} s: "
                           f"{self._log_tail()}")

    def _log_tail(self) -> str:
        if self.log_path is None or not self.log_path.exists():
            return ""
        return self.log_path.read_text(errors="replace")[-400:].strip()

    def restart(self, home: str, down_s: float = 2.0, timeout_s: float = 20.0) -> None:
        """Kill the firmware at once (a power cut: no goodbye on its links) and start it
        again ``down_s`` later (a flight controller's bootloader and start-up take
        seconds before its first message; SITL's take a fraction of one) at ``home``
        (``lat,lon,alt,heading``): an autopilot rebooting on a boat that stays where it
        was. Parameters are the defaults again, as after a reboot with ``-w``; its TCP
        ports close and open again."""
        self._end_process(grace_s=0.0)
        time.sleep(down_s)
        self.start(timeout_s, home=home)

    def stop(self) -> None:
        """SIGTERM, then SIGKILL after 5 s; the scratch folder goes with it."""
        self._end_process(grace_s=5.0)
        if self._own_workdir and self.workdir is not None:
            shutil.rmtree(self.workdir, ignore_errors=True)

    def _end_process(self, grace_s: float) -> None:
        p, self.process = self.process, None
        end_process_group(p, grace_s)

    def __enter__(self) -> SitlProcess:
        return self.start() if self.process is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _listening(port: int) -> bool:
    """Whether a TCP socket listens on 127.0.0.1:``port`` (from ``/proc/net/tcp``)."""
    want = f"0100007F:{port:04X}"
    any_addr = f"00000000:{port:04X}"
    for line in Path("/proc/self/net/tcp").read_text().splitlines()[1:]:
        parts = line.split()
        if len(parts) > 3 and parts[3] == "0A" and parts[1] in (want, any_addr):
            return True
    return False

"""PX4 SITL with its built-in SIH physics: the Ackermann rover (airframe 10045), the real
PX4 firmware, headless, as a child process.

From ``../shared/px4-sitl`` (or ``$PADDYPILOT_PX4_SITL``); its README.txt has the ports and
what a probe measured. PX4 sends each of its links to a fixed UDP port on 127.0.0.1 from
start-up, and a client binds that port: the offboard (onboard API) link goes to 14540,
the ground station's to 14550. One PX4 runs per instance number ``-i N``: it holds a lock
``/tmp/px4_lock-N`` and every port moves by N, so :class:`Px4Sitl` takes the first free
instance and two runs on one machine (or a run and a person's PX4) do not collide.

Like ArduPilot SITL it is started only inside a private network namespace
(:func:`sim.sitl.reexec_in_private_network`).

PX4's start-up script calls its module commands (``px4-param``, ...) as links to the
``px4`` binary beside it. A copy that kept them as plain files (the shared one has
3-byte files saying "px4") cannot start: the runner links them afresh in its scratch
folder (:func:`client_links`) and starts ``px4`` from there.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

from paddypilot.guidance import CoverageConfig, GuidanceConfig
from paddypilot.sim.sitl import SitlUnavailable, end_process_group, require_private_network

PX4_SITL_ENV = "PADDYPILOT_PX4_SITL"
SHARED_PX4_SITL = Path(__file__).resolve().parents[1].parent / "shared" / "px4-sitl"
#: The airframe and simulator of the SIH Ackermann rover (run_rover.sh's environment).
ROVER_ENV = {"PX4_SYS_AUTOSTART": "10045", "PX4_SIM_MODEL": "sihsim_rover_ackermann",
             "PX4_SIMULATOR": "sihsim", "HEADLESS": "1"}
#: UDP ports PX4 sends to for instance 0: the offboard link and the ground station's.
OFFBOARD_PORT = 14540
GCS_PORT = 14550
#: Instances tried for a free lock.
MAX_INSTANCES = 10
#: The SIH Ackermann rover does not move below about 0.75 m/s with its default
#: parameters: velocity setpoints of 0.5, 0.6, 0.65 and 0.7 m/s moved it under 0.2 m in
#: 6 s, 0.8 m/s moved it 5.7-6.7 m (its speed controller has no integral term to
#: overcome the simulated wheels' friction). So a scenario on it cruises at 1.2 m/s and
#: never slows below 75 % of that (0.9 m/s).
SIH_ROVER_SPEED_M_S = 1.2
SIH_ROVER_MIN_SPEED_FRACTION = 0.75
#: It brakes hard: stopped from 1.6 m/s, it slowed 0.35 s later and then at about
#: 2.7 m/s^2 (a rudder boat's 1 m/s^2 made guidance stop it 1.1-1.5 m short of the end).
SIH_ROVER_STOP_DECEL_M_S2 = 2.5
#: The line-of-sight law's lead (``los_lag_m``) is a rudder boat's v tau under a heading
#: loop; this rover steers towards its velocity setpoint's direction and slips 5-12 deg
#: sideways, and the lead only amplified its weave. One 10 m lane at moderate, the SITL
#: lane test's case, with ArduPilot SITL running beside it on 2 cores: lead 0.53 m
#: (the boat's) left the lane in 3 of 8 runs (75-95 % in lane, RMS up to 14.5 cm), 0.3 m
#: held 95-100 % in 5 (RMS 2.9-7.8 cm), none (the plain law) 99-100 % in 8 (RMS
#: 2.4-6.7 cm, max 4.8-12.3 cm).
SIH_ROVER_LOS_LAG_M = 0.0


def sih_rover_guidance(guidance: GuidanceConfig) -> GuidanceConfig:
    """``guidance`` for the SIH rover: never slower than it moves, its own braking, no
    heading-lag lead."""
    return replace(guidance, min_speed_fraction=max(guidance.min_speed_fraction,
                                                    SIH_ROVER_MIN_SPEED_FRACTION),
                   stop_decel_m_s2=SIH_ROVER_STOP_DECEL_M_S2, los_lag_m=SIH_ROVER_LOS_LAG_M)


def sih_rover_coverage(coverage: CoverageConfig) -> CoverageConfig:
    """``coverage`` for the SIH rover: it turns no slower than it moves at all.

    At a boat's 0.5 m/s turn it crept at 0.3-0.5 m/s, its velocity read as a 0.24-0.45
    m/s current, and the turn speed raised for that current (to its 1.2 m/s cruise)
    mid-bulb took it 1.0-1.1 m off the turn path: the pass held in the first turn in 6
    of 11 two-lane runs."""
    floor_m_s = SIH_ROVER_SPEED_M_S * SIH_ROVER_MIN_SPEED_FRACTION
    return replace(coverage, turn_speed_m_s=max(coverage.turn_speed_m_s, floor_m_s))


def find_px4_sitl() -> Path:
    """The px4-sitl folder: ``$PADDYPILOT_PX4_SITL`` or ``../shared/px4-sitl``.

    Raises
    ------
    SitlUnavailable
        With where it looked, when there is no ``bin/px4``.
    """
    given = os.environ.get(PX4_SITL_ENV)
    root = Path(given) if given else SHARED_PX4_SITL
    binary = root / "bin" / "px4"
    if binary.is_file() and os.access(binary, os.X_OK) and (root / "etc").is_dir():
        return root
    where = f"${PX4_SITL_ENV}={given}" if given else str(SHARED_PX4_SITL)
    raise SitlUnavailable(f"no PX4 SITL (bin/px4 and etc/) at {where} (set {PX4_SITL_ENV} "
                          "to its folder)")


def client_links(root: Path, into: Path) -> Path:
    """A ``bin`` folder in ``into`` where ``px4`` and each ``px4-<module>`` are links to
    ``root``'s binary (and ``px4-alias.sh`` a copy): what the start-up script runs."""
    binary = (root / "bin" / "px4").absolute()
    bin_dir = into / "bin"
    bin_dir.mkdir(parents=True, exist_ok=True)
    for entry in (root / "bin").iterdir():
        target = bin_dir / entry.name
        if entry.name.endswith(".sh"):
            shutil.copyfile(entry, target)
        else:
            target.symlink_to(binary)
    return bin_dir / "px4"


def free_instance() -> int:
    """The first PX4 instance number whose lock nobody holds.

    PX4 holds a POSIX record lock (``fcntl``), which a BSD ``flock`` does not see: a
    check by ``flock`` took instance 0 beside a PX4 still running on it, and the new one
    exited "PX4 server already running for instance 0"."""
    for n in range(MAX_INSTANCES):
        path = Path(tempfile.gettempdir()) / f"px4_lock-{n}"
        try:
            with open(path, "a") as f:
                fcntl.lockf(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                fcntl.lockf(f, fcntl.LOCK_UN)
            return n
        except OSError:
            continue
    raise RuntimeError(f"every PX4 instance 0-{MAX_INSTANCES - 1} is taken (/tmp/px4_lock-N)")


@dataclass
class Px4Sitl:
    """PX4 SITL's SIH rover as a child process, in a scratch folder; a context manager.

    :attr:`connection` is the companion's link (the offboard port), :attr:`gcs` the
    ground station's."""

    root: Path | None = None
    instance: int | None = None
    speed_factor: float = 1.0
    process: subprocess.Popen[bytes] | None = None
    workdir: Path | None = None

    @property
    def connection(self) -> str:
        return f"udpin:127.0.0.1:{OFFBOARD_PORT + (self.instance or 0)}"

    @property
    def gcs(self) -> str:
        return f"udpin:127.0.0.1:{GCS_PORT + (self.instance or 0)}"

    def start(self) -> Px4Sitl:
        require_private_network()
        root = self.root or find_px4_sitl()
        self.root = root
        if self.instance is None:
            self.instance = free_instance()
        self.workdir = Path(tempfile.mkdtemp(prefix="paddypilot-px4-"))
        px4 = client_links(root, self.workdir)
        run_dir = self.workdir / "run"  # parameters, dataman, logs
        run_dir.mkdir()
        env = os.environ | ROVER_ENV | {"PX4_SIM_SPEED_FACTOR": f"{self.speed_factor:g}"}
        log = open(self.workdir / "px4.log", "ab")
        self.process = subprocess.Popen(
            [str(px4), "-i", str(self.instance), "-d", str((root / "etc").absolute())],
            cwd=run_dir, env=env, stdout=log, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, start_new_session=True)
        log.close()
        time.sleep(1.0)
        if self.process.poll() is not None:
            raise RuntimeError(f"PX4 SITL exited with {self.process.returncode}: "
                               f"{self.log_tail()}")
        return self

    def log_tail(self) -> str:
        path = None if self.workdir is None else self.workdir / "px4.log"
        return "" if path is None or not path.exists() else \
            path.read_text(errors="replace")[-600:].strip()

    def restart(self, down_s: float = 2.0) -> None:
        """Kill PX4 at once (a power cut: no goodbye on its links) and start it again,
        same instance and ports, ``down_s`` later, in a fresh scratch folder: it boots
        disarmed at its home, its estimator in a new local frame."""
        self._end_process(grace_s=0.0)
        self._remove_workdir()
        time.sleep(down_s)
        self.start()

    def stop(self) -> None:
        """SIGTERM, then SIGKILL after 5 s; the scratch folder goes with it."""
        self._end_process(grace_s=5.0)
        self._remove_workdir()

    def _end_process(self, grace_s: float) -> None:
        p, self.process = self.process, None
        end_process_group(p, grace_s)

    def _remove_workdir(self) -> None:
        if self.workdir is not None:
            shutil.rmtree(self.workdir, ignore_errors=True)
            self.workdir = None

    def __enter__(self) -> Px4Sitl:
        return self.start() if self.process is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()

"""``paddypilot service``: start the companion on boot, on the boat's computer.

Writes, with the real paths of this installation:

* the systemd unit ``/etc/systemd/system/paddypilot.service``: ``paddypilot run --config
  FILE`` as a system user in the ``video`` (the camera) and ``dialout`` (the autopilot's
  serial port) groups, its logs in ``/var/lib/paddypilot``, restarted on failure,
  stopped by SIGTERM (the companion sends a stop, flushes its log and exits 0);
* the udev rules ``/etc/udev/rules.d/99-paddypilot.rules``: ``/dev/rowcam`` for the camera
  and ``/dev/autopilot`` for the autopilot, by USB vendor:product id (and serial number,
  for two devices of one make), so that the names do not change with the order USB
  enumerates in; the unit waits for both.

``--root DIR`` writes under DIR instead of ``/`` (to look before installing, or to build
an image).
"""

from __future__ import annotations

import argparse
import os
import pwd
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

UNIT_PATH = Path("etc/systemd/system/paddypilot.service")
RULES_PATH = Path("etc/udev/rules.d/99-paddypilot.rules")
#: The groups that own the camera (/dev/video*) and the serial ports (/dev/tty*).
GROUPS = ("video", "dialout")
CAMERA_LINK = "rowcam"
AUTOPILOT_LINK = "autopilot"


@dataclass(frozen=True)
class UsbId:
    """A USB device by vendor and product id (4 hex digits each) and, optionally, its
    serial number: what ``udevadm info -a -n /dev/video0`` calls idVendor, idProduct,
    serial."""

    vendor: str
    product: str
    serial: str | None = None

    @classmethod
    def parse(cls, text: str) -> UsbId:
        parts = text.split(":", 2)
        if len(parts) < 2 or not all(len(p) == 4 and _is_hex(p) for p in parts[:2]):
            raise argparse.ArgumentTypeError(
                f"{text!r}: expected VENDOR:PRODUCT[:SERIAL] in hex, e.g. 046d:0825 (see "
                "`lsusb` or `udevadm info -a -n DEVICE`)")
        return cls(parts[0].lower(), parts[1].lower(), parts[2] if len(parts) > 2 else None)

    def match(self) -> str:
        serial = f', ATTRS{{serial}}=="{self.serial}"' if self.serial else ""
        return f'ATTRS{{idVendor}}=="{self.vendor}", ATTRS{{idProduct}}=="{self.product}"{serial}'


def _is_hex(text: str) -> bool:
    try:
        int(text, 16)
    except ValueError:
        return False
    return True


def udev_rules(camera: UsbId | None, autopilot: UsbId | None, uart: str | None) -> str:
    """Rules giving the camera and the autopilot stable names (``/dev/rowcam``,
    ``/dev/autopilot``), tagged for systemd so that the unit can wait for them."""
    lines = ["# paddypilot: stable device names, whatever order USB enumerates in.",
             "# Written by `paddypilot service`; reload: sudo udevadm control --reload && "
             "sudo udevadm trigger"]
    if camera is not None:
        # index 0: a UVC camera makes two nodes, the capture one and a metadata one.
        lines.append(f'SUBSYSTEM=="video4linux", ATTR{{index}}=="0", {camera.match()}, '
                     f'SYMLINK+="{CAMERA_LINK}", GROUP="video", TAG+="systemd"')
    if autopilot is not None:
        lines.append(f'SUBSYSTEM=="tty", {autopilot.match()}, SYMLINK+="{AUTOPILOT_LINK}", '
                     'GROUP="dialout", TAG+="systemd"')
    if uart is not None:
        lines.append(f'KERNEL=="{uart}", SYMLINK+="{AUTOPILOT_LINK}", GROUP="dialout", '
                     'TAG+="systemd"')
    return "\n".join(lines) + "\n"


def unit(exec_start: list[str], user: str, waits_for: list[str]) -> str:
    """The systemd unit that runs ``exec_start`` as ``user``, after the devices
    ``waits_for`` (their /dev names) exist."""
    devices = " ".join(f"dev-{name}.device" for name in waits_for)
    after = f"{devices} " if devices else ""
    return "\n".join([
        "# paddypilot: the crop-row guidance companion. Written by `paddypilot service`.",
        "# Logs: journalctl -u paddypilot -f; telemetry logs in /var/lib/paddypilot/runs",
        "[Unit]",
        "Description=paddypilot crop-row guidance companion",
        *([f"Wants={devices}"] if devices else []),
        f"After={after}network-online.target",
        "",
        "[Service]",
        "Type=simple",
        f"User={user}",
        f"SupplementaryGroups={' '.join(GROUPS)}",
        "StateDirectory=paddypilot",
        "WorkingDirectory=/var/lib/paddypilot",
        f"ExecStart={shlex.join(exec_start)}",
        "# SIGTERM: the companion sends a stop (if commanding), flushes its log, exits 0.",
        "KillSignal=SIGTERM",
        "TimeoutStopSec=10",
        "Restart=on-failure",
        "RestartSec=2",
        "# The loop must not be starved by other work on a 2-4 core board.",
        "Nice=-5",
        "",
        "[Install]",
        "WantedBy=multi-user.target",
        ""])


def exec_start(config: Path) -> list[str]:
    """``paddypilot run`` of this installation (the interpreter it runs in)."""
    return [str(Path(sys.executable).absolute()), "-m", "paddypilot", "run", "--config",
            str(config.absolute()), "--quiet"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion.desk.cli import SUBCOMMANDS

    p = sub.add_parser(
        "service", help=SUBCOMMANDS["service"],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=__doc__.split("\n\n", 1)[1] if __doc__ else "",
        epilog="examples:\n"
        "  sudo .venv/bin/paddypilot service --config /etc/paddypilot/paddypilot.toml \\\n"
        "       --camera-usb 046d:0825 --autopilot-usb 2dae:1016 --enable\n"
        "  paddypilot service --config paddypilot.toml --uart ttyAMA0 --root /tmp/look\n"
        "then set in the config: [run] source = \"/dev/rowcam\", [run.link] connection = "
        "\"/dev/autopilot,921600\"")
    p.add_argument("--config", type=Path, required=True,
                   help="the paddypilot.toml the service runs with")
    p.add_argument("--user", default="paddypilot",
                   help="the system user it runs as (default paddypilot; create it with "
                   "`useradd --system paddypilot`)")
    p.add_argument("--camera-usb", type=UsbId.parse, metavar="VENDOR:PRODUCT[:SERIAL]",
                   help="the camera's USB id -> /dev/rowcam")
    p.add_argument("--autopilot-usb", type=UsbId.parse, metavar="VENDOR:PRODUCT[:SERIAL]",
                   help="the autopilot's USB id -> /dev/autopilot")
    p.add_argument("--uart", metavar="KERNEL_NAME",
                   help="or the autopilot on a UART, e.g. ttyAMA0 (a Pi's GPIO 14/15) -> "
                   "/dev/autopilot")
    p.add_argument("--root", type=Path, default=Path("/"),
                   help="write under this folder instead of / (default /)")
    p.add_argument("--enable", action="store_true",
                   help="then reload udev and systemd and enable and start the service")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from paddypilot.companion.config import load_config

    if args.autopilot_usb is not None and args.uart is not None:
        raise SystemExit("service: --autopilot-usb or --uart, not both")
    cfg = load_config(args.config)  # a config the service cannot start with is refused now
    _warn_about_names(cfg, args)
    try:
        pwd.getpwnam(args.user)
    except KeyError:
        print(f"service: warning: no user {args.user!r}: create it with `sudo useradd "
              f"--system --home /var/lib/paddypilot {args.user}`", file=sys.stderr)
    waits = [n for n, given in ((CAMERA_LINK, args.camera_usb),
                                (AUTOPILOT_LINK, args.autopilot_usb or args.uart)) if given]
    written = []
    for rel, text in ((UNIT_PATH, unit(exec_start(args.config), args.user, waits)),
                      (RULES_PATH, udev_rules(args.camera_usb, args.autopilot_usb, args.uart))):
        path = args.root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        written.append(path)
        print(f"wrote {path}")
    steps = [["udevadm", "control", "--reload"], ["udevadm", "trigger"],
             ["systemctl", "daemon-reload"], ["systemctl", "enable", "--now", "paddypilot"]]
    if args.enable and args.root == Path("/"):
        for step in steps:
            subprocess.run(step, check=True)
        print("paddypilot is enabled and started: journalctl -u paddypilot -f")
    else:
        print("then: " + " && ".join("sudo " + shlex.join(s) for s in steps))
    return 0


def _warn_about_names(cfg, args: argparse.Namespace) -> None:  # type: ignore[no-untyped-def]
    """The config should use the names the rules make."""
    if args.camera_usb is not None and cfg.run.source != f"/dev/{CAMERA_LINK}":
        print(f"service: warning: [run] source is {cfg.run.source!r}; the rules name the "
              f"camera /dev/{CAMERA_LINK}", file=sys.stderr)
    connection = cfg.run.link.connection
    if (args.autopilot_usb is not None or args.uart is not None) and \
            not connection.startswith(f"/dev/{AUTOPILOT_LINK}"):
        print(f"service: warning: [run.link] connection is {connection!r}; the rules name "
              f"the autopilot /dev/{AUTOPILOT_LINK} (e.g. \"/dev/{AUTOPILOT_LINK},921600\")",
              file=sys.stderr)
    if os.geteuid() != 0 and args.root == Path("/"):
        print("service: warning: writing to /etc needs root (sudo)", file=sys.stderr)

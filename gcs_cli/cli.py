"""``gcs``: the ground station command line (MAVLink on the GCS link).

``gcs status`` waits for the vehicle's HEARTBEAT (and EXTENDED_SYS_STATE, LOCAL_POSITION_NED
when they come) and prints its mode, armed and landed state and position.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from gcs_cli.dashboard import add_dashboard_parser  # noqa: E402
from gcs_cli.log_cli import add_log_parser  # noqa: E402
from gcs_cli.px4_modes import mode_name  # noqa: E402

LANDED = {0: "unknown", 1: "on ground", 2: "in air", 3: "taking off", 4: "landing"}


class GcsError(RuntimeError):
    """A refusal or a timeout; the message says what happened."""


def status(connect: str, sysid: int, timeout_s: float) -> dict[str, Any]:
    """Collect the vehicle's status over ``connect`` (a pymavlink URL)."""
    conn = mavutil.mavlink_connection(connect, source_system=255, source_component=190)
    try:
        deadline = time.monotonic() + timeout_s
        out: dict[str, Any] = {}
        while time.monotonic() < deadline:
            m = conn.recv_match(blocking=True, timeout=0.2)
            if m is None or m.get_srcSystem() != sysid or m.get_srcComponent() != 1:
                continue
            t = m.get_type()
            if t == "HEARTBEAT":
                out["mode"] = mode_name(m.custom_mode)
                out["armed"] = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            elif t == "EXTENDED_SYS_STATE":
                out["landed"] = LANDED.get(m.landed_state, str(m.landed_state))
            elif t == "LOCAL_POSITION_NED":
                out["position_ned_m"] = [round(m.x, 3), round(m.y, 3), round(m.z, 3)]
            if {"mode", "landed", "position_ned_m"} <= out.keys():
                return out
        if "mode" not in out:
            raise GcsError(f"no heartbeat from system {sysid} on {connect} "
                           f"within {timeout_s:.0f} s")
        return out
    finally:
        conn.close()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``gcs``."""
    p = argparse.ArgumentParser(prog="gcs", description="monoflight ground station")
    p.add_argument("--connect", default="udpin:0.0.0.0:14550", help="pymavlink URL")
    p.add_argument("--sysid", type=int, default=1)
    p.add_argument("--timeout", type=float, default=10.0)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("status", help="mode, armed and landed state, position")
    add_dashboard_parser(sub)
    add_log_parser(sub)
    args = p.parse_args(argv)
    if getattr(args, "func", None) is not None:  # subcommands that run themselves
        return int(args.func(args))
    url = args.connect.replace("udpin://", "udpin:").replace("udpout://", "udpout:")
    try:
        st = status(url, args.sysid, args.timeout)
    except GcsError as exc:
        print(f"gcs: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(st))
    else:
        pos = st.get("position_ned_m")
        print(f"mode {st['mode']}, {'armed' if st['armed'] else 'disarmed'}, "
              f"{st.get('landed', 'landed state unknown')}"
              + (f", position N {pos[0]} E {pos[1]} D {pos[2]} m" if pos else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Mission files: QGroundControl ``.plan`` (JSON) and CSV of local NED waypoints.

A mission is a tuple of :class:`Item` (MAVLink's mission item fields). A ``.plan`` file is
QGroundControl's format (``fileType`` "Plan", ``mission.items`` of ``SimpleItem`` with
``command``, ``frame``, ``params`` [param1..param7], ``autoContinue``;
``mission.plannedHomePosition`` [lat deg, lon deg, alt m AMSL]). A CSV file holds local
NED waypoints, one a row: ``N,E,D[,hold]`` [m, m, m, s], with an optional header row,
blank lines and ``#`` comments allowed.

Every error is a :class:`PlanError` whose message names the file, and the item or line
and the field. Apart from reading and writing the named file, nothing here does I/O.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from wire.config import non_finite_path, read_text

EARTH_RADIUS_M = 6_371_000.0  # the autopilot's local-tangent-plane projection radius
NAN = math.nan

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_FRAME_GLOBAL = 0
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_FRAME_GLOBAL_INT = 5
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_FRAME_GLOBAL_TERRAIN_ALT = 10
MAV_FRAME_GLOBAL_TERRAIN_ALT_INT = 11
GLOBAL_FRAMES = frozenset({MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_INT,
                           MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV_FRAME_GLOBAL_TERRAIN_ALT,
                           MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})
RELATIVE_FRAMES = frozenset({MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
MAX_ABS_LOCAL_M = 10_000.0
CSV_HEADER = ("N", "E", "D", "hold")
_HEADER_WORDS = {"n", "e", "d", "hold", "north", "east", "down", "north_m", "east_m",
                 "down_m", "hold_s"}
PX4_FIRMWARE_TYPE = 12  # MAV_AUTOPILOT_PX4, as QGroundControl writes it
QUADROTOR_VEHICLE_TYPE = 2


class PlanError(ValueError):
    """A mission file that cannot be read or written; the message names file and field."""


@dataclass(frozen=True)
class Item:
    """One mission item as MAVLink carries it.

    ``command`` is a MAV_CMD, ``frame`` a MAV_FRAME. In global frames ``x``, ``y`` are
    latitude and longitude [deg] and ``z`` the altitude [m] (AMSL, or above home in the
    relative frames); in MAV_FRAME_LOCAL_NED they are north, east, down [m]; in
    MAV_FRAME_MISSION they are the command's param5..param7. For a waypoint ``param1`` is
    the hold time [s] and ``param2`` the acceptance radius [m] (0: the vehicle's default).
    NaN means "not set".
    """

    command: int
    frame: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = NAN
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    autocontinue: bool = True

    @property
    def is_global(self) -> bool:
        """True when ``x``, ``y`` are latitude and longitude."""
        return self.frame in GLOBAL_FRAMES

    @property
    def is_local(self) -> bool:
        """True when ``x``, ``y``, ``z`` are local north, east, down [m]."""
        return self.frame == MAV_FRAME_LOCAL_NED


def waypoint_ned(north_m: float, east_m: float, down_m: float, hold_s: float = 0.0) -> Item:
    """A local NED waypoint (MAV_CMD_NAV_WAYPOINT in MAV_FRAME_LOCAL_NED)."""
    return Item(MAV_CMD_NAV_WAYPOINT, MAV_FRAME_LOCAL_NED, param1=hold_s, x=north_m, y=east_m,
                z=down_m)


@dataclass(frozen=True)
class Plan:
    """A mission and, when known, the planned home [lat deg, lon deg, alt m AMSL]."""

    items: tuple[Item, ...]
    home: tuple[float, float, float] | None = None


# -- frames ------------------------------------------------------------------------------
def local_of(lat_deg: float, lon_deg: float, home: tuple[float, float, float]
             ) -> tuple[float, float]:
    """North, east [m] of a latitude/longitude from ``home`` (the autopilot's projection)."""
    lat0, lon0, _ = home
    n = math.radians(lat_deg - lat0) * EARTH_RADIUS_M
    e = math.radians(lon_deg - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return n, e


def global_of(north_m: float, east_m: float, home: tuple[float, float, float]
              ) -> tuple[float, float]:
    """Latitude, longitude [deg] of a local north/east [m] from ``home``."""
    lat0, lon0, _ = home
    lat = lat0 + math.degrees(north_m / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat, lon


def to_local(item: Item, home: tuple[float, float, float]) -> Item:
    """``item`` in MAV_FRAME_LOCAL_NED (global items projected about ``home``; altitudes
    above home or AMSL become down [m]). Local and non-positional items are unchanged."""
    if not item.is_global:
        return item
    if item.frame in (MAV_FRAME_GLOBAL_TERRAIN_ALT, MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
        raise PlanError("terrain-relative altitudes cannot be turned into local NED")
    n, e = local_of(item.x, item.y, home)
    down = -item.z if item.frame in RELATIVE_FRAMES else home[2] - item.z
    return replace(item, frame=MAV_FRAME_LOCAL_NED, x=n, y=e, z=down)


def to_global(item: Item, home: tuple[float, float, float]) -> Item:
    """``item`` in MAV_FRAME_GLOBAL_RELATIVE_ALT (altitude above home); others unchanged."""
    if not item.is_local:
        return item
    lat, lon = global_of(item.x, item.y, home)
    return replace(item, frame=MAV_FRAME_GLOBAL_RELATIVE_ALT, x=lat, y=lon, z=-item.z)


# -- QGroundControl .plan ----------------------------------------------------------------
def _number(v: Any, where: str) -> float:
    if v is None:
        return NAN  # QGroundControl writes NaN parameters as null
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise PlanError(f"{where}: expected a number or null, got {json.dumps(v)}")
    return float(v)


def _integer(obj: dict[str, Any], key: str, where: str) -> int:
    if key not in obj:
        raise PlanError(f"{where}.{key}: missing")
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise PlanError(f"{where}.{key}: expected a non-negative integer, got {json.dumps(v)}")
    return v


def parse_plan(text: str, name: str = "<plan>") -> Plan:
    """Parse QGroundControl ``.plan`` JSON; ``name`` (the file) prefixes every error."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlanError(f"{name}: not JSON: {exc.msg} (line {exc.lineno}, column "
                        f"{exc.colno})") from None
    if not isinstance(doc, dict):
        raise PlanError(f"{name}: expected a JSON object (a QGroundControl plan)")
    where = non_finite_path(doc)
    if where is not None:  # json reads NaN and Infinity; a plan writes null for "not set"
        raise PlanError(f"{name}: {where}: not a finite number (null means not set)")
    if doc.get("fileType") != "Plan":
        raise PlanError(f"{name}: fileType: expected \"Plan\", got "
                        f"{json.dumps(doc.get('fileType'))}")
    mission = doc.get("mission")
    if not isinstance(mission, dict):
        raise PlanError(f"{name}: mission: missing or not an object")
    raw_items = mission.get("items")
    if not isinstance(raw_items, list):
        raise PlanError(f"{name}: mission.items: missing or not a list")
    items: list[Item] = []
    for i, raw in enumerate(raw_items):
        where = f"{name}: mission.items[{i}]"
        if not isinstance(raw, dict):
            raise PlanError(f"{where}: expected an object")
        kind = raw.get("type")
        if kind == "ComplexItem":
            raise PlanError(f"{where}: ComplexItem ({raw.get('complexItemType', '?')}) is not "
                            "supported: save the plan with its survey/pattern expanded, or "
                            "use simple waypoints")
        if kind != "SimpleItem":
            raise PlanError(f"{where}.type: expected \"SimpleItem\", got {json.dumps(kind)}")
        command = _integer(raw, "command", where)
        frame = _integer(raw, "frame", where)
        params = raw.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise PlanError(f"{where}.params: expected a list of 7 numbers (param1..param7)")
        p = [_number(v, f"{where}.params[{k}]") for k, v in enumerate(params)]
        auto = raw.get("autoContinue", True)
        if not isinstance(auto, bool):
            raise PlanError(f"{where}.autoContinue: expected true or false")
        item = Item(command, frame, p[0], p[1], p[2], p[3], p[4], p[5], p[6], auto)
        _check_position(item, where)
        items.append(item)
    home = None
    hp = mission.get("plannedHomePosition")
    if hp is not None:
        if not isinstance(hp, list) or len(hp) != 3:
            raise PlanError(f"{name}: mission.plannedHomePosition: expected [lat, lon, alt]")
        h = [_number(v, f"{name}: mission.plannedHomePosition[{k}]") for k, v in enumerate(hp)]
        home = (h[0], h[1], h[2])
    return Plan(tuple(items), home)


def _check_position(item: Item, where: str) -> None:
    pos_cmd = item.command in (MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_LAND)
    if item.is_global and pos_cmd:
        if not (math.isnan(item.x) or -90.0 <= item.x <= 90.0):
            raise PlanError(f"{where}.params[4]: latitude {item.x} out of [-90, 90]")
        if not (math.isnan(item.y) or -180.0 <= item.y <= 180.0):
            raise PlanError(f"{where}.params[5]: longitude {item.y} out of [-180, 180]")
    if item.is_local:
        for k, v in ((4, item.x), (5, item.y), (6, item.z)):
            if math.isfinite(v) and abs(v) > MAX_ABS_LOCAL_M:
                raise PlanError(f"{where}.params[{k}]: {v} m is more than "
                                f"{MAX_ABS_LOCAL_M:.0f} m from the origin")


def _json_number(v: float) -> float | None:
    return None if math.isnan(v) else v


def format_plan(plan: Plan) -> str:
    """QGroundControl ``.plan`` JSON text of ``plan`` (NaN written as null)."""
    items = []
    for i, it in enumerate(plan.items):
        entry: dict[str, Any] = {
            "autoContinue": it.autocontinue,
            "command": it.command,
            "doJumpId": i + 1,
            "frame": it.frame,
            "params": [_json_number(v) for v in (it.param1, it.param2, it.param3, it.param4,
                                                  it.x, it.y, it.z)],
            "type": "SimpleItem",
        }
        if it.is_global:
            entry.update({"AMSLAltAboveTerrain": None, "Altitude": _json_number(it.z),
                          "AltitudeMode": 1 if it.frame in RELATIVE_FRAMES else 2})
        items.append(entry)
    home = plan.home if plan.home is not None else (0.0, 0.0, 0.0)
    doc = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "QGroundControl",
        "mission": {
            "version": 2,
            "firmwareType": PX4_FIRMWARE_TYPE,
            "vehicleType": QUADROTOR_VEHICLE_TYPE,
            "cruiseSpeed": 3,
            "hoverSpeed": 1,
            "globalPlanAltitudeMode": 1,
            "plannedHomePosition": [_json_number(v) for v in home],
            "items": items,
        },
        "geoFence": {"version": 2, "circles": [], "polygons": []},
        "rallyPoints": {"version": 2, "points": []},
    }
    return json.dumps(doc, indent=4) + "\n"


# -- CSV N,E,D,hold ----------------------------------------------------------------------
def parse_csv(text: str, name: str = "<csv>") -> Plan:
    """Parse ``N,E,D[,hold]`` rows (local NED [m], hold [s]) into local waypoints."""
    items: list[Item] = []
    rows = csv.reader(io.StringIO(text))
    seen_data = False
    for row in rows:
        lineno = rows.line_num
        cells = [c.strip() for c in row]
        if not cells or all(not c for c in cells) or cells[0].startswith("#"):
            continue
        if not seen_data and all(c.lower() in _HEADER_WORDS for c in cells if c):
            seen_data = True  # a header row
            continue
        seen_data = True
        if len(cells) not in (3, 4):
            raise PlanError(f"{name}:{lineno}: expected 3 or 4 columns (N,E,D[,hold]), got "
                            f"{len(cells)}")
        vals = []
        for col, cell in zip(CSV_HEADER, cells, strict=False):
            try:
                v = float(cell)
            except ValueError:
                raise PlanError(f"{name}:{lineno}: column {col}: {cell!r} is not a "
                                "number") from None
            if not math.isfinite(v):
                raise PlanError(f"{name}:{lineno}: column {col}: {cell!r} is not finite")
            if col != "hold" and abs(v) > MAX_ABS_LOCAL_M:
                raise PlanError(f"{name}:{lineno}: column {col}: {v} m is more than "
                                f"{MAX_ABS_LOCAL_M:.0f} m from the origin")
            if col == "hold" and v < 0:
                raise PlanError(f"{name}:{lineno}: column hold: {v} s is negative")
            vals.append(v)
        items.append(waypoint_ned(vals[0], vals[1], vals[2], vals[3] if len(vals) > 3 else 0.0))
    return Plan(tuple(items))


def format_csv(plan: Plan, name: str = "<csv>") -> str:
    """``N,E,D,hold`` text of a mission of waypoints (global ones projected about
    ``plan.home``); PlanError for items that are not waypoints."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(CSV_HEADER)
    for i, it in enumerate(plan.items):
        if it.command != MAV_CMD_NAV_WAYPOINT:
            raise PlanError(f"{name}: item {i}: command {it.command} is not a waypoint "
                            "(16); a CSV holds only N,E,D,hold waypoints: use a .plan file")
        if it.is_global:
            if plan.home is None:
                raise PlanError(f"{name}: item {i}: a global waypoint needs the home position "
                                "to be written as N,E,D")
            it = to_local(it, plan.home)
        if not it.is_local:
            raise PlanError(f"{name}: item {i}: frame {it.frame} has no position")
        hold = it.param1 if math.isfinite(it.param1) else 0.0
        w.writerow([_fmt(it.x), _fmt(it.y), _fmt(it.z), _fmt(hold)])
    return out.getvalue()


def _fmt(v: float) -> str:
    s = f"{v:.4f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


# -- files -------------------------------------------------------------------------------
def _kind(path: Path) -> str:
    ext = path.suffix.lower()
    if ext in (".plan", ".json"):
        return "plan"
    if ext == ".csv":
        return "csv"
    raise PlanError(f"{path}: unknown mission file type {ext or '(none)'!r}: use .plan "
                    "(QGroundControl) or .csv (N,E,D,hold)")


def load(path: str | Path) -> Plan:
    """Read a ``.plan`` or ``.csv`` mission file."""
    p = Path(path)
    kind = _kind(p)
    text = read_text(p, PlanError, not_text="not a text file")
    return parse_plan(text, str(p)) if kind == "plan" else parse_csv(text, str(p))


def save(path: str | Path, plan: Plan) -> None:
    """Write ``plan`` as ``.plan`` or ``.csv`` (by the file's extension)."""
    p = Path(path)
    text = format_plan(plan) if _kind(p) == "plan" else format_csv(plan, str(p))
    try:
        p.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise PlanError(f"{p}: cannot write: {exc.strerror or exc}") from None

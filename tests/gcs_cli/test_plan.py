"""Mission files: QGroundControl .plan and CSV N,E,D,hold (gcs_cli.plan)."""

import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gcs_cli import plan
from gcs_cli.plan import Item, Plan, PlanError

HOME = (47.397742, 8.545594, 488.0)

# What QGroundControl 4.x writes for a take-off and two waypoints (relative altitude).
QGC_PLAN = """{
    "fileType": "Plan",
    "geoFence": {"circles": [], "polygons": [], "version": 2},
    "groundStation": "QGroundControl",
    "mission": {
        "cruiseSpeed": 15,
        "firmwareType": 12,
        "globalPlanAltitudeMode": 1,
        "hoverSpeed": 5,
        "items": [
            {"AMSLAltAboveTerrain": null, "Altitude": 2, "AltitudeMode": 1,
             "autoContinue": true, "command": 22, "doJumpId": 1, "frame": 3,
             "params": [0, 0, 0, null, 47.397742, 8.545594, 2], "type": "SimpleItem"},
            {"AMSLAltAboveTerrain": null, "Altitude": 2, "AltitudeMode": 1,
             "autoContinue": true, "command": 16, "doJumpId": 2, "frame": 3,
             "params": [1.5, 0, 0, null, 47.3977555, 8.5456, 2], "type": "SimpleItem"},
            {"AMSLAltAboveTerrain": null, "Altitude": 2.5, "AltitudeMode": 1,
             "autoContinue": false, "command": 16, "doJumpId": 3, "frame": 3,
             "params": [0, 0.3, 0, 90, 47.3977555, 8.5456125, 2.5], "type": "SimpleItem"}
        ],
        "plannedHomePosition": [47.397742, 8.545594, 488.0],
        "vehicleType": 2,
        "version": 2
    },
    "rallyPoints": {"points": [], "version": 2},
    "version": 1
}
"""


def same(a: Item, b: Item) -> bool:
    """Items equal, NaN equal to NaN."""
    for f in ("command", "frame", "autocontinue"):
        if getattr(a, f) != getattr(b, f):
            return False
    for f in ("param1", "param2", "param3", "param4", "x", "y", "z"):
        u, v = getattr(a, f), getattr(b, f)
        if not (u == v or (math.isnan(u) and math.isnan(v))):
            return False
    return True


def test_a_qgroundcontrol_plan_parses_into_its_items_and_home():
    p = plan.parse_plan(QGC_PLAN, "mission.plan")
    assert p.home == HOME
    assert [it.command for it in p.items] == [22, 16, 16]
    assert all(it.frame == plan.MAV_FRAME_GLOBAL_RELATIVE_ALT and it.is_global for it in p.items)
    wp = p.items[1]
    assert (wp.x, wp.y, wp.z, wp.param1) == (47.3977555, 8.5456, 2.0, 1.5)
    assert math.isnan(wp.param4)  # null is NaN
    assert p.items[2].autocontinue is False and p.items[2].param4 == 90.0


def test_a_written_plan_reads_back_the_same_and_is_valid_qgc_json():
    items = (Item(22, 3, z=2.0, x=HOME[0], y=HOME[1]),
             Item(16, 3, 1.0, 0.2, 0.0, math.nan, 47.3977, 8.5457, 2.0),
             plan.waypoint_ned(1.0, -2.0, -1.5, 0.5),
             Item(20, 2))
    text = plan.format_plan(Plan(items, HOME))
    doc = json.loads(text)  # strict JSON: NaN written as null
    assert doc["fileType"] == "Plan" and doc["mission"]["plannedHomePosition"] == list(HOME)
    assert doc["mission"]["items"][1]["params"][3] is None
    assert doc["mission"]["items"][0]["AltitudeMode"] == 1
    back = plan.parse_plan(text, "x.plan")
    assert back.home == HOME
    assert len(back.items) == len(items)
    assert all(same(a, b) for a, b in zip(items, back.items, strict=True))


def _doc(**mission_overrides):
    doc = json.loads(QGC_PLAN)
    doc["mission"].update(mission_overrides)
    return doc


def _item(**over):
    it = {"autoContinue": True, "command": 16, "doJumpId": 1, "frame": 3,
          "params": [0, 0, 0, None, 47.39, 8.54, 2], "type": "SimpleItem"}
    it.update(over)
    return it


@pytest.mark.parametrize("text, expected", [
    ("{not json", "f.plan: not JSON"),
    ("[1, 2]", "f.plan: expected a JSON object"),
    (json.dumps({"fileType": "Mission"}), 'f.plan: fileType: expected "Plan", got "Mission"'),
    (json.dumps({"fileType": "Plan"}), "f.plan: mission: missing"),
    (json.dumps(_doc(items={"a": 1})), "f.plan: mission.items: missing or not a list"),
    (json.dumps(_doc(items=[_item(), 5])), "f.plan: mission.items[1]: expected an object"),
    (json.dumps(_doc(items=[_item(type="ComplexItem", complexItemType="survey")])),
     "f.plan: mission.items[0]: ComplexItem (survey) is not supported"),
    (json.dumps(_doc(items=[_item(type="Other")])), 'mission.items[0].type: expected'),
    (json.dumps(_doc(items=[{k: v for k, v in _item().items() if k != "command"}])),
     "f.plan: mission.items[0].command: missing"),
    (json.dumps(_doc(items=[_item(frame=-1)])), "mission.items[0].frame: expected a non-neg"),
    (json.dumps(_doc(items=[_item(params=[0, 0, 0, 0, 1, 2])])),
     "f.plan: mission.items[0].params: expected a list of 7"),
    (json.dumps(_doc(items=[_item(params=[0, 0, 0, 0, "47", 8, 2])])),
     'f.plan: mission.items[0].params[4]: expected a number or null, got "47"'),
    (json.dumps(_doc(items=[_item(params=[0, 0, 0, 0, 95.0, 8, 2])])),
     "f.plan: mission.items[0].params[4]: latitude 95.0 out of [-90, 90]"),
    (json.dumps(_doc(items=[_item(params=[0, 0, 0, 0, 45.0, 190, 2])])),
     "mission.items[0].params[5]: longitude 190"),
    (json.dumps(_doc(items=[_item(autoContinue="yes")])),
     "f.plan: mission.items[0].autoContinue: expected true or false"),
    (json.dumps(_doc(plannedHomePosition=[1, 2])), "f.plan: mission.plannedHomePosition"),
    (json.dumps(_doc(items=[_item(frame=1, params=[0, 0, 0, 0, 20000, 0, -1])])),
     "mission.items[0].params[4]: 20000"),
])
def test_a_bad_plan_is_refused_naming_the_file_and_the_field(text, expected):
    with pytest.raises(PlanError) as exc:
        plan.parse_plan(text, "f.plan")
    assert expected in str(exc.value)


def test_csv_rows_with_header_comments_and_optional_hold_are_local_waypoints():
    text = "# square\nN,E,D,hold\n1.5,0,-1.5\n\n 1.5 , 1.5 , -1.5 , 2\n"
    p = plan.parse_csv(text, "sq.csv")
    assert p.home is None
    assert [(it.x, it.y, it.z, it.param1) for it in p.items] == [
        (1.5, 0.0, -1.5, 0.0), (1.5, 1.5, -1.5, 2.0)]
    assert all(it.command == 16 and it.frame == plan.MAV_FRAME_LOCAL_NED for it in p.items)


@pytest.mark.parametrize("text, expected", [
    ("N,E,D\n1,2,abc\n", "w.csv:2: column D: 'abc' is not a number"),
    ("1,2\n", "w.csv:1: expected 3 or 4 columns (N,E,D[,hold]), got 2"),
    ("1,2,3,4,5\n", "w.csv:1: expected 3 or 4 columns"),
    ("1,2,3\n1,2,3,-1\n", "w.csv:2: column hold: -1.0 s is negative"),
    ("1,inf,3\n", "w.csv:1: column E: 'inf' is not finite"),
    ("1,2,nan\n", "w.csv:1: column D: 'nan' is not finite"),
    ("20000,0,-1\n", "w.csv:1: column N: 20000.0 m is more than 10000 m"),
    ("1,2,3\nN,E,D\n", "w.csv:2: column N: 'N' is not a number"),  # a header only comes first
])
def test_a_bad_csv_row_is_refused_naming_the_line_and_the_column(text, expected):
    with pytest.raises(PlanError) as exc:
        plan.parse_csv(text, "w.csv")
    assert str(exc.value) == expected or expected in str(exc.value)


coord = st.floats(-500, 500, allow_nan=False).map(lambda v: round(v, 4))
hold = st.floats(0, 60, allow_nan=False).map(lambda v: round(v, 4))


@given(st.lists(st.tuples(coord, coord, coord, hold), max_size=30))
def test_csv_written_then_read_gives_the_same_waypoints(rows):
    items = tuple(plan.waypoint_ned(*r) for r in rows)
    back = plan.parse_csv(plan.format_csv(Plan(items)), "r.csv")
    assert [(it.x, it.y, it.z, it.param1) for it in back.items] == [
        (n + 0.0, e + 0.0, d + 0.0, h + 0.0) for n, e, d, h in rows]


@given(st.floats(-2000, 2000), st.floats(-2000, 2000), st.floats(-100, 100))
def test_local_to_global_and_back_is_the_identity_to_a_millimetre(n, e, d):
    wp = plan.waypoint_ned(n, e, d)
    g = plan.to_global(wp, HOME)
    assert g.is_global and g.z == pytest.approx(-d)
    back = plan.to_local(g, HOME)
    assert (back.x, back.y, back.z) == pytest.approx((n, e, d), abs=1e-3)


def test_an_amsl_waypoint_becomes_local_down_from_the_home_altitude():
    n, e = 3.0, -4.0
    lat, lon = plan.global_of(n, e, HOME)
    it = plan.to_local(Item(16, plan.MAV_FRAME_GLOBAL, x=lat, y=lon, z=HOME[2] + 2.5), HOME)
    assert (it.x, it.y, it.z) == pytest.approx((n, e, -2.5), abs=1e-6)


def test_csv_writes_global_waypoints_about_home_and_refuses_what_it_cannot_hold():
    lat, lon = plan.global_of(2.0, 1.0, HOME)
    wp = Item(16, plan.MAV_FRAME_GLOBAL_RELATIVE_ALT, x=lat, y=lon, z=1.5)
    text = plan.format_csv(Plan((wp,), HOME))
    assert text.splitlines() == ["N,E,D,hold", "2,1,-1.5,0"]
    with pytest.raises(PlanError, match="o.csv: item 0: a global waypoint needs the home"):
        plan.format_csv(Plan((wp,)), "o.csv")
    with pytest.raises(PlanError, match="o.csv: item 1: command 22 is not a waypoint"):
        plan.format_csv(Plan((plan.waypoint_ned(0, 0, -1), Item(22, 3, z=2.0)), HOME), "o.csv")


def test_files_by_extension_and_file_errors_name_the_file(tmp_path):
    p = Plan((plan.waypoint_ned(1, 2, -3, 4),), None)
    for name in ("m.plan", "m.csv"):
        plan.save(tmp_path / name, p)
        back = plan.load(tmp_path / name)
        assert [(it.x, it.y, it.z, it.param1) for it in back.items] == [(1, 2, -3, 4)]
    with pytest.raises(PlanError, match=r"m\.txt: unknown mission file type '\.txt'"):
        plan.load(tmp_path / "m.txt")
    with pytest.raises(PlanError, match=r"nope\.plan: cannot read: No such file"):
        plan.load(tmp_path / "nope.plan")
    (tmp_path / "bin.csv").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(PlanError, match=r"bin\.csv: not a text file"):
        plan.load(tmp_path / "bin.csv")
    with pytest.raises(PlanError, match="cannot write"):
        plan.save(tmp_path / "no_dir" / "m.plan", p)

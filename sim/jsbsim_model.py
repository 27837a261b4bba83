"""Generate a JSBSim aircraft definition from an :class:`~sim.airframe.Airframe`.

The generated model has no engines: each rotor is an external force along body -z at
its hub, the rotors' summed reaction torque is one external body-z moment, and scripted
disturbances are three external forces in the local NED frame at the centre of gravity.
The plant sets their magnitudes every 1 ms step. Body drag is a JSBSim aerodynamics
function of the body-axis airspeed, so that steady wind and the turbulence
(:mod:`sim.turbulence`, set as JSBSim's gust) act on the vehicle through the air mass.
Four skid contacts give ground contact.

JSBSim's structural frame is x aft, y right, z up (metres here, via unit="M"); body FRD
positions convert as (x, y, z)_struct = (-x, y, -z)_frd with the CG at the origin.
"""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import escape

from sim.airframe import Airframe

LBS_PER_N = 0.224808943
FT_PER_M = 3.280839895
LBSFT_PER_NM = LBS_PER_N * FT_PER_M
SLUG_FT3_PER_KG_M3 = 0.00194032

DISTURBANCE_AXES = ("north", "east", "down")
WRENCH_AXES = ("x", "y", "z")


def _loc(x: float, y: float, z: float) -> str:
    return f'<location unit="M"><x>{x:.6f}</x><y>{y:.6f}</y><z>{z:.6f}</z></location>'


def _drag_axis(axis: str, vel_prop: str, c1: float, c2: float) -> str:
    # F = -(c1 v + c2 v|v|) with v in ft/s and F in lbs: convert the coefficients.
    c1_lbs = c1 * LBS_PER_N / FT_PER_M
    c2_lbs = c2 * LBS_PER_N / FT_PER_M**2
    return f"""
    <axis name="{axis}">
      <function name="aero/force/drag_{axis.lower()}">
        <sum>
          <product><value>{-c1_lbs:.9g}</value><property>{vel_prop}</property></product>
          <product><value>{-c2_lbs:.9g}</value><property>{vel_prop}</property>
            <abs><property>{vel_prop}</property></abs></product>
        </sum>
      </function>
    </axis>"""


def aircraft_xml(af: Airframe, wrench: bool = False) -> str:
    """Return the JSBSim aircraft XML text for ``af``; ``wrench`` adds a body-frame force
    (x, y, z) at the CG and a body x and y moment, set per step (the yaw moment is
    ``rotor_yaw``)."""
    ixx, iyy, izz = af.inertia_kgm2
    rotors = []
    for i, r in enumerate(af.rotors):
        x, y, z = r.pos_frd_m
        ax = r.axis_frd
        direction = ("<x>0</x><y>0</y><z>-1</z>" if ax == (0.0, 0.0, -1.0) else
                     f"<x>{ax[0]:.9g}</x><y>{ax[1]:.9g}</y><z>{ax[2]:.9g}</z>")
        rotors.append(
            f"""
    <force name="rotor{i}" frame="BODY" unit="LBS">
      {_loc(-x, y, -z)}
      <direction>{direction}</direction>
    </force>"""
        )
    if wrench:  # the realised vehicle's rotor drag, flapping and tilt (sim.vehicle)
        for name, d in zip(WRENCH_AXES, ((1, 0, 0), (0, 1, 0), (0, 0, 1)), strict=True):
            rotors.append(
                f"""
    <force name="wrench_f{name}" frame="BODY" unit="LBS">
      {_loc(0, 0, 0)}
      <direction><x>{d[0]}</x><y>{d[1]}</y><z>{d[2]}</z></direction>
    </force>""")
        for name, d in zip(WRENCH_AXES[:2], ((1, 0, 0), (0, 1, 0)), strict=True):
            rotors.append(
                f"""
    <moment name="wrench_m{name}" frame="BODY" unit="LBSFT">
      <direction><x>{d[0]}</x><y>{d[1]}</y><z>{d[2]}</z></direction>
    </moment>""")
    dist = []
    for name, d in zip(DISTURBANCE_AXES, ((1, 0, 0), (0, 1, 0), (0, 0, 1)), strict=True):
        dist.append(
            f"""
    <force name="push_{name}" frame="LOCAL" unit="LBS">
      {_loc(0, 0, 0)}
      <direction><x>{d[0]}</x><y>{d[1]}</y><z>{d[2]}</z></direction>
    </force>"""
        )
    g = af.gear
    contacts = []
    k_lbs_ft = g.spring_n_per_m * LBS_PER_N / FT_PER_M
    c_lbs_fps = g.damping_ns_per_m * LBS_PER_N / FT_PER_M
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, -1), (-1, 1))):
        w = g.skid_half_width_m
        contacts.append(
            f"""
    <contact type="STRUCTURE" name="skid{i}">
      {_loc(-sx * w, sy * w, -g.height_below_cg_m)}
      <static_friction>{g.friction_static}</static_friction>
      <dynamic_friction>{g.friction_dynamic}</dynamic_friction>
      <spring_coeff unit="LBS/FT">{k_lbs_ft:.6f}</spring_coeff>
      <damping_coeff unit="LBS/FT/SEC">{c_lbs_fps:.6f}</damping_coeff>
    </contact>"""
        )
    c1 = af.drag.linear_ns_per_m
    c2 = af.drag.quadratic_ns2_per_m2
    return f"""<?xml version="1.0"?>
<fdm_config name="{escape(af.name)}" version="2.0" release="BETA">
  <fileheader>
    <author>monoflight sim (generated)</author>
    <description>Multirotor {escape(af.name)}: rotors are external forces</description>
  </fileheader>
  <metrics>
    <wingarea unit="FT2">1.0</wingarea>
    <wingspan unit="FT">1.0</wingspan>
    <chord unit="FT">1.0</chord>
    <htailarea unit="FT2">0</htailarea>
    <htailarm unit="FT">0</htailarm>
    <vtailarea unit="FT2">0</vtailarea>
    <vtailarm unit="FT">0</vtailarm>
    <location name="AERORP" unit="M"><x>0</x><y>0</y><z>0</z></location>
    <location name="EYEPOINT" unit="M"><x>0</x><y>0</y><z>0</z></location>
    <location name="VRP" unit="M"><x>0</x><y>0</y><z>0</z></location>
  </metrics>
  <mass_balance>
    <ixx unit="KG*M2">{ixx}</ixx>
    <iyy unit="KG*M2">{iyy}</iyy>
    <izz unit="KG*M2">{izz}</izz>
    <ixy unit="KG*M2">0</ixy>
    <ixz unit="KG*M2">0</ixz>
    <iyz unit="KG*M2">0</iyz>
    <emptywt unit="KG">{af.mass_kg}</emptywt>
    <location name="CG" unit="M"><x>0</x><y>0</y><z>0</z></location>
  </mass_balance>
  <ground_reactions>{"".join(contacts)}
  </ground_reactions>
  <external_reactions>{"".join(rotors)}
    <moment name="rotor_yaw" frame="BODY" unit="LBSFT">
      <direction><x>0</x><y>0</y><z>1</z></direction>
    </moment>{"".join(dist)}
  </external_reactions>
  <propulsion/>
  <aerodynamics>{_drag_axis("X", "velocities/u-aero-fps", c1[0], c2[0])}{
        _drag_axis("Y", "velocities/v-aero-fps", c1[1], c2[1])}{
        _drag_axis("Z", "velocities/w-aero-fps", c1[2], c2[2])}
  </aerodynamics>
</fdm_config>
"""


def write_aircraft(af: Airframe, root: Path, wrench: bool = False) -> Path:
    """Write ``root/aircraft/<name>/<name>.xml`` (JSBSim's layout) and return its path
    (``wrench``: see :func:`aircraft_xml`)."""
    d = root / "aircraft" / af.name
    d.mkdir(parents=True, exist_ok=True)
    for sub in ("engine", "systems"):
        (root / sub).mkdir(exist_ok=True)
    path = d / f"{af.name}.xml"
    path.write_text(aircraft_xml(af, wrench))
    return path

"""The play-table scene as MJCF, built in Python from primitives only.

Layout (metres; table surface at z = 0; x to the right, y away from the static camera):

    back   [ cabinet with sliding door (x -0.38..0.06) ]   [ drawer housing (x 0.14..0.38) ]
           green light and light bulb on the cabinet top
    middle            red / blue / pink blocks (random each reset)
    front  [ push button (-0.30, -0.10) ]                  [ slider switch (0.21..0.29, -0.15) ]

The gripper is a body on three slide joints (world x, y, z) driven by force-limited position
actuators, with two position-controlled fingers that close along x. It cannot rotate, and because
every actuator force is capped and every joint limit is stiff, no action can push a part past its
range or pull a finger out of the hand (a welded mocap body could do both: the weld has no force
limit). Its body origin is the tool centre point (TCP), midway between the finger tips, so "put the
TCP at p" means "put the finger tips around p". Handles are vertical posts so that one grasp
primitive (straddle, close, move) works for every part.
"""

from __future__ import annotations

from .config import PlayTableConfig

# --- articulated parts: joint ranges (the behaviour midpoints are the range centres) -------------
BUTTON_TRAVEL = 0.012  # how far the button cap can be pushed down
BUTTON_PRESS_DEPTH = 0.008  # pushing deeper than this toggles the green light (rising edge)
BUTTON_RELEASE_DEPTH = 0.003  # the cap must come back above this before the next toggle
SWITCH_RANGE = 0.08  # slider switch, 0 = off (left), 0.08 = on (right)
DRAWER_RANGE = 0.15  # drawer, 0 = closed, 0.15 = open (pulled toward the camera)
DOOR_RANGE = 0.20  # sliding door, 0 = far left, 0.2 = far right

# --- fixed positions ------------------------------------------------------------------------------
BUTTON_XY = (-0.30, -0.10)
BUTTON_TOP_Z = 0.055  # top of the cap at rest
SWITCH_X0, SWITCH_Y, SWITCH_Z = 0.21, -0.15, 0.05  # knob centre at switch = 0
DRAWER_HANDLE_X, DRAWER_HANDLE_Y0, DRAWER_HANDLE_Z = 0.26, 0.0725, 0.06  # handle centre at drawer = 0
DOOR_HANDLE_X0, DOOR_HANDLE_Y, DOOR_HANDLE_Z = -0.25, 0.16, 0.11  # handle centre at door = 0
BLOCK_HALF = 0.025
BLOCK_REGION_X = (-0.20, 0.10)  # block centres are drawn here (clear of every fixture and path)
BLOCK_REGION_Y = (-0.18, 0.09)
# Centre-to-centre: blocks never overlap, and a hand descending on one with its fingers at the
# expert's pre-grasp opening (outer faces 5.4 cm from the TCP) clears a neighbour at any yaw
# (half-extent up to 3.3 cm); the force-limited hand cannot shove a neighbour out of the way.
BLOCK_MIN_DISTANCE = 0.09

# --- gripper --------------------------------------------------------------------------------------
FINGER_OPEN = 0.045  # finger joint value when open (gap between inner faces = 2 * (0.001 + q))
# TCP range (the hand's slide-joint ranges). Tight enough that an open finger or the palm can never
# push a block over the table edge (table x +-0.45, y +-0.35): 0.34 + 0.058 (open finger's outer
# face) + 0.025 (block half) < 0.45, and -0.28 - 0.02 (palm) - 0.025 > -0.35.
WORKSPACE_LOW = (-0.34, -0.28, 0.005)
WORKSPACE_HIGH = (0.34, 0.28, 0.32)
# Hand actuators: stiff enough to track a 2 cm/step (0.4 m/s) target within ~1 cm, and force-capped
# so that pushing into anything (a part at its stop, the cabinet, the table) can never break it.
HAND_KP = 1500.0  # N/m
HAND_KV = 30.0  # N s/m (about critical damping for the 0.2 kg hand; top speed = force cap / kv)
HAND_FORCE = 15.0  # N, per axis; a part needs < 5 N to move at full speed
FINGER_KP = 400.0
FINGER_FORCE = 20.0
# Joint limits: MuJoCo's default limit is soft (solref 0.02); these stiff settings keep every part,
# finger and hand axis within a fraction of a millimetre of its range under the capped forces.
LIMIT_SOLREF = "0.004 1"  # the stiffest time constant MuJoCo allows at a 2 ms timestep (2 dt)
LIMIT_SOLIMP = "0.99 0.999 0.001"
TABLE_HALF = (0.45, 0.35)  # table top half sizes in x and y (the validity check keeps blocks on it)
RIM_HALF_THICKNESS, RIM_HALF_HEIGHT = 0.005, 0.025  # the (invisible) rim is 1 cm wide and 5 cm high
# Round things that the hand can touch (button cap, wrist) collide as boxes: MuJoCo's general convex
# collider misjudges a flat finger face resting on a cylinder's flat face (a sudden 3 cm
# "penetration" that threw the fingers through each other), while box-box contacts are analytic.
# The cylinders are kept for looks only; the collision boxes sit in a geom group the renderer hides.
HIDDEN_GROUP = 3
VISUAL_ONLY = 'contype="0" conaffinity="0" density="0"'

LIGHT_OFF_RGBA = (0.08, 0.22, 0.08, 1.0)
LIGHT_ON_RGBA = (0.15, 1.0, 0.15, 1.0)
BULB_OFF_RGBA = (0.30, 0.30, 0.28, 1.0)
BULB_ON_RGBA = (1.0, 0.92, 0.2, 1.0)
BLOCK_RGBA = {"red": "0.85 0.1 0.1 1", "blue": "0.1 0.25 0.9 1", "pink": "1.0 0.45 0.75 1"}


def _post(name: str, pos: str, rgba: str = "0.15 0.15 0.15 1") -> str:
    """A vertical handle post (the thing the fingers straddle)."""
    return (
        f'<geom name="{name}" type="box" size="0.01 0.01 0.025" pos="{pos}" rgba="{rgba}" friction="1.5 0.01 0.001"/>'
    )


def _rim() -> str:
    hx, hy = TABLE_HALF
    t, h = RIM_HALF_THICKNESS, RIM_HALF_HEIGHT
    sides = (
        ("rim_front", (0, -hy + t, h), (hx, t, h)),
        ("rim_back", (0, hy - t, h), (hx, t, h)),
        ("rim_left", (-hx + t, 0, h), (t, hy, h)),
        ("rim_right", (hx - t, 0, h), (t, hy, h)),
    )
    return "\n    ".join(
        f'<geom name="{name}" type="box" size="{sx} {sy} {sz}" pos="{px} {py} {pz}" rgba="0.62 0.56 0.46 1" group="{HIDDEN_GROUP}"/>'
        for name, (px, py, pz), (sx, sy, sz) in sides
    )


def build_scene_xml(config: PlayTableConfig) -> str:
    """Return the MJCF string of the play table for ``config`` (image size and timestep)."""
    size = int(config.image_size)
    blocks = "\n".join(
        f"""
    <body name="block_{c}" pos="{-0.1 + 0.1 * i} 0 {BLOCK_HALF}">
      <freejoint name="block_{c}"/>
      <geom name="block_{c}" type="box" size="{BLOCK_HALF} {BLOCK_HALF} {BLOCK_HALF}" rgba="{BLOCK_RGBA[c]}"
            mass="0.06" friction="1.5 0.01 0.001" condim="4" contype="2" conaffinity="2"/>
    </body>"""
        for i, c in enumerate(("red", "blue", "pink"))
    )
    bx, by = BUTTON_XY
    return f"""
<mujoco model="playtable">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{config.physics_timestep}" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="{max(size, 128)}" offheight="{max(size, 128)}"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>
  <default>
    <!-- Collision bits: 1 = furniture, parts and hand; 2 = blocks. Blocks collide with the table,
         the fixed furniture, the hand and each other, but not with the moving parts (door, drawer,
         button, switch knob): only the hand operates a part, so a block shoved across the table
         can never fire a part's behaviour with the hand far away. -->
    <geom solref="0.004 1" solimp="0.95 0.99 0.001" contype="1" conaffinity="3"/>
    <default class="part">
      <geom conaffinity="1"/>
    </default>
    <default class="static">
      <geom contype="1" conaffinity="1"/>
    </default>
    <default class="limit">
      <joint solreflimit="{LIMIT_SOLREF}" solimplimit="{LIMIT_SOLIMP}"/>
    </default>
  </default>
  <worldbody>
    <light directional="true" pos="0 -0.5 1.5" dir="0 0.3 -1" diffuse="0.5 0.5 0.5" castshadow="false"/>
    <camera name="static" pos="0 -0.56 0.6" xyaxes="1 0 0 0 0.669 0.743" fovy="54"/>
    <geom name="floor" type="plane" size="2 2 0.1" pos="0 0 -0.6" rgba="0.35 0.38 0.42 1"/>
    <geom name="table" type="box" size="0.45 0.35 0.02" pos="0 0 -0.02" rgba="0.78 0.72 0.6 1"/>
    <!-- an invisible low rim round the table top: a block shoved by another block (the hand's reach
         alone keeps it on the table) stops at the edge instead of falling to the floor. Hidden
         (geom group 3) because drawing four more boxes cost 8-10 % of the render time. -->
    {_rim()}

    <!-- cabinet with a sliding door on its front face; lights on top -->
    <body name="cabinet" pos="-0.16 0.26 0">
      <geom name="cabinet" type="box" size="0.22 0.06 0.12" pos="0 0 0.12" rgba="0.55 0.42 0.3 1"/>
      <geom name="cabinet_slot" type="box" size="0.2 0.002 0.1" pos="0 -0.0605 0.12" rgba="0.12 0.1 0.08 1"
            contype="0" conaffinity="0"/>
      <geom name="green_light" type="box" size="0.05 0.035 0.012" pos="-0.14 0 0.252" rgba="{" ".join(map(str, LIGHT_OFF_RGBA))}"/>
      <geom name="bulb_stand" type="cylinder" size="0.01 0.015" pos="0.11 0 0.255" rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0"/>
      <geom name="bulb" type="sphere" size="0.035" pos="0.11 0 0.29" rgba="{" ".join(map(str, BULB_OFF_RGBA))}"/>
    </body>
    <body childclass="part" name="door" pos="{DOOR_HANDLE_X0} 0.19 0.12">
      <joint name="door" type="slide" class="limit" axis="1 0 0" range="0 {DOOR_RANGE}" damping="8" frictionloss="0.3" armature="0.05"/>
      <geom name="door" type="box" size="0.1 0.004 0.1" rgba="0.2 0.45 0.55 1" mass="0.5"/>
      <geom name="door_stem" type="box" size="0.006 0.009 0.006" pos="0 -0.013 {DOOR_HANDLE_Z - 0.12}" rgba="0.15 0.15 0.15 1"/>
      {_post("door_handle", f"0 {DOOR_HANDLE_Y - 0.19} {DOOR_HANDLE_Z - 0.12}")}
    </body>

    <!-- drawer housing (solid block) and the drawer (an open tray that slides toward the camera) -->
    <body name="drawer_housing" pos="0.26 0.21 0">
      <geom name="drawer_housing" type="box" size="0.12 0.11 0.05" pos="0 0 0.05" rgba="0.55 0.42 0.3 1"/>
    </body>
    <body childclass="part" name="drawer" pos="{DRAWER_HANDLE_X} 0.21 0">
      <joint name="drawer" type="slide" class="limit" axis="0 -1 0" range="0 {DRAWER_RANGE}" damping="8" frictionloss="0.3" armature="0.05"/>
      <geom name="drawer_front" type="box" size="0.11 0.006 0.045" pos="0 -0.114 0.05" rgba="0.85 0.6 0.3 1" mass="0.3"/>
      <geom name="drawer_bottom" type="box" size="0.1 0.1 0.004" pos="0 0 0.012" rgba="0.7 0.5 0.3 1" mass="0.2"/>
      <geom name="drawer_side_l" type="box" size="0.004 0.1 0.035" pos="-0.1 0 0.045" rgba="0.7 0.5 0.3 1" mass="0.05"/>
      <geom name="drawer_side_r" type="box" size="0.004 0.1 0.035" pos="0.1 0 0.045" rgba="0.7 0.5 0.3 1" mass="0.05"/>
      <!-- handle: a thin neck the fingers close around and a wide plate in front of it, so a pull
           hooks the fingers behind the plate instead of relying on friction -->
      <geom name="drawer_handle" type="box" size="0.006 0.0175 0.025" pos="0 {DRAWER_HANDLE_Y0 - 0.21} {DRAWER_HANDLE_Z}"
            rgba="0.15 0.15 0.15 1" friction="1.5 0.01 0.001"/>
      <geom name="drawer_plate" type="box" size="0.022 0.005 0.025" pos="0 {DRAWER_HANDLE_Y0 - 0.0225 - 0.21} {DRAWER_HANDLE_Z}"
            rgba="0.15 0.15 0.15 1"/>
    </body>

    <!-- push button (the cap floats above its base so that it never rests on it) -->
    <body name="button_base" pos="{bx} {by} 0">
      <geom name="button_base" type="box" size="0.04 0.04 0.015" pos="0 0 0.015" rgba="0.25 0.25 0.28 1"/>
    </body>
    <body childclass="part" name="button" pos="{bx} {by} {BUTTON_TOP_Z - 0.01}">
      <joint name="button" type="slide" class="limit" axis="0 0 1" range="{-BUTTON_TRAVEL} 0" stiffness="300" springref="0.01"
             damping="3" armature="0.02"/>
      <geom name="button" type="box" size="0.022 0.022 0.01" mass="0.05" group="{HIDDEN_GROUP}"/>
      <geom name="button_cap" type="cylinder" size="0.028 0.01" rgba="0.9 0.15 0.1 1" {VISUAL_ONLY}/>
    </body>

    <!-- slider switch: a knob post on a rail -->
    <body name="switch_rail" pos="{SWITCH_X0 + SWITCH_RANGE / 2} {SWITCH_Y} 0">
      <geom name="switch_rail" type="box" size="0.075 0.015 0.01" pos="0 0 0.01" rgba="0.25 0.25 0.28 1"/>
    </body>
    <body childclass="part" name="switch" pos="{SWITCH_X0} {SWITCH_Y} {SWITCH_Z}">
      <joint name="switch" type="slide" class="limit" axis="1 0 0" range="0 {SWITCH_RANGE}" damping="6" frictionloss="0.3" armature="0.05"/>
      <geom name="switch_knob" type="box" size="0.011 0.011 0.028" rgba="0.95 0.95 0.95 1" mass="0.05" friction="1.5 0.01 0.001"/>
    </body>

    {blocks}

    <!-- gripper: slide joints along world x, y, z (no rotation); origin = tool centre point between
         the finger tips. Light and gravity-compensated: its motion is set by the actuators alone. -->
    <body name="gripper" pos="0 0 0" gravcomp="1">
      <joint name="gripper_x" type="slide" axis="1 0 0" range="{WORKSPACE_LOW[0]} {WORKSPACE_HIGH[0]}" class="limit"/>
      <joint name="gripper_y" type="slide" axis="0 1 0" range="{WORKSPACE_LOW[1]} {WORKSPACE_HIGH[1]}" class="limit"/>
      <joint name="gripper_z" type="slide" axis="0 0 1" range="{WORKSPACE_LOW[2]} {WORKSPACE_HIGH[2]}" class="limit"/>
      <geom name="palm" type="box" size="0.06 0.02 0.012" pos="0 0 0.072" rgba="0.3 0.3 0.32 1" mass="0.1"/>
      <geom name="wrist" type="box" size="0.018 0.018 0.04" pos="0 0 0.124" mass="0.04" group="{HIDDEN_GROUP}"/>
      <geom name="wrist_shell" type="cylinder" size="0.02 0.04" pos="0 0 0.124" rgba="0.4 0.4 0.42 1" {VISUAL_ONLY}/>
      <camera name="wrist" pos="0 -0.06 0.1" xyaxes="1 0 0 0 0.866 0.5" fovy="75"/>
      <body name="finger_left" gravcomp="1">
        <joint name="finger_left" type="slide" axis="-1 0 0" range="0 {FINGER_OPEN}" damping="5" armature="0.01" class="limit"/>
        <geom name="finger_left" type="box" size="0.006 0.012 0.03" pos="-0.007 0 0.03" rgba="0.2 0.2 0.2 1"
              mass="0.03" friction="2 0.02 0.002" condim="4"/>
      </body>
      <body name="finger_right" gravcomp="1">
        <joint name="finger_right" type="slide" axis="1 0 0" range="0 {FINGER_OPEN}" damping="5" armature="0.01" class="limit"/>
        <geom name="finger_right" type="box" size="0.006 0.012 0.03" pos="0.007 0 0.03" rgba="0.2 0.2 0.2 1"
              mass="0.03" friction="2 0.02 0.002" condim="4"/>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="button_base" body2="button"/>
    <exclude body1="switch_rail" body2="switch"/>
    <exclude body1="drawer_housing" body2="drawer"/>
    <exclude body1="cabinet" body2="door"/>
  </contact>

  <actuator>
    <position name="gripper_x" joint="gripper_x" kp="{HAND_KP}" kv="{HAND_KV}" forcerange="{-HAND_FORCE} {HAND_FORCE}"
              ctrlrange="{WORKSPACE_LOW[0]} {WORKSPACE_HIGH[0]}"/>
    <position name="gripper_y" joint="gripper_y" kp="{HAND_KP}" kv="{HAND_KV}" forcerange="{-HAND_FORCE} {HAND_FORCE}"
              ctrlrange="{WORKSPACE_LOW[1]} {WORKSPACE_HIGH[1]}"/>
    <position name="gripper_z" joint="gripper_z" kp="{HAND_KP}" kv="{HAND_KV}" forcerange="{-HAND_FORCE} {HAND_FORCE}"
              ctrlrange="{WORKSPACE_LOW[2]} {WORKSPACE_HIGH[2]}"/>
    <position name="finger_left" joint="finger_left" kp="{FINGER_KP}" forcerange="{-FINGER_FORCE} {FINGER_FORCE}" ctrlrange="0 {FINGER_OPEN}"/>
    <position name="finger_right" joint="finger_right" kp="{FINGER_KP}" forcerange="{-FINGER_FORCE} {FINGER_FORCE}" ctrlrange="0 {FINGER_OPEN}"/>
  </actuator>
</mujoco>
"""

"""Numbers of the simulated machine and of the manoeuvring course (thesis §2.2.2, Fig. 2.2, Table 2.5).

Everything geometric lives here, once: the MJCF generator (:mod:`.mjcf`), the analytic kinematics
(:mod:`.kinematics`) and the environment (:mod:`.env`) all read these constants, so the model, the
forward kinematics used for observations and the scripted controllers cannot drift apart.

Frame.  All positions are in the *base frame*: origin on the ground under the swing axis, ``x``
forward along the tracks (the arm points along ``+x`` at zero swing), ``y`` to the left, ``z`` up.
The base (tracks and lower frame) is welded to the world, as in the thesis' stationary task.

Sources of the machine numbers (a ~21 t excavator of the class of a Caterpillar 320):

* Thesis §2.2.2: 21-ton hydraulic excavator, 119 kW engine; heavy-duty bucket 1067 mm wide, 768 kg,
  0.83 m³, digging force 164.4 kN; physics and rendering at 60 Hz.
* Caterpillar 320 public technical specification sheet (C7.1 and C4.4 editions; figures quoted are
  the sheet's, rounded): boom 5.7 m ("Reach boom"), stick 2.9 m ("R2.9"), swing speed 11.25-11.3 rpm,
  maximum swing torque 74 kN·m, engine rated at 1,800 rpm (operation 1,650 rpm), 117-121 kW net,
  main implement flow 429 L/min at 35 MPa, boom cylinders 2 x 120 mm bore, stick cylinder 140 mm bore,
  bucket cylinder 120 mm bore, ISO stick digging force ~107 kN, bucket tip radius ~1.45 m
  (1470 mm for the 1.14 m³ HD bucket), tail swing radius 2830 mm, counterweight clearance 1050 mm,
  cab height 2960 mm, track length 4450 mm (3650 mm between roller centres), track gauge 2380 mm,
  600 mm standard shoes, counterweight 4.2 t, maximum reach at ground ~9.9 m.
* Component masses that the sheet does not list (boom, stick, house) are *our estimates* for a 20 t
  class machine (boom with its cylinders ~1.9 t, stick with its cylinder ~1.0 t); they are marked
  "estimate" below.  The house mass is chosen so that the whole machine weighs 21 t.

Joint conventions.  Swing is a hinge about ``+z`` (positive = counter-clockwise seen from above, i.e.
to the left).  Boom, stick and bucket are hinges about ``-y`` so that a positive angle rotates the link
*upwards* in the arm's vertical plane.  The boom angle is the elevation of the boom's pin-to-pin line
above the horizontal; the stick angle is measured from the boom's line, the bucket angle from the
stick's line (the bucket's own line runs from its pin to the teeth).  So the absolute elevations of the
three links are ``b``, ``b + s`` and ``b + s + k``.
"""

from __future__ import annotations

import dataclasses
import math

# --------------------------------------------------------------------------------------------------
# Machine
# --------------------------------------------------------------------------------------------------

JOINTS = ("swing", "boom", "stick", "bucket")

#: Total operating mass (thesis §2.2.2: "21-ton").
MACHINE_MASS = 21_000.0

# Undercarriage (welded to the world; its geoms exist for self-contact and for the ground pressures).
TRACK_GAUGE = 2.38  # m, centre-to-centre (CAT 320 sheet)
TRACK_LENGTH = 4.45  # m, overall (sheet)
TRACK_CONTACT_LENGTH = 3.65  # m, between the end roller centres (sheet): the loaded ground length
TRACK_SHOE_WIDTH = 0.60  # m, standard shoes (sheet)
TRACK_RADIUS = 0.45  # m, half the track height (~0.9 m), capsule radius

# Swing bearing: the house frame sits on the swing axis at the counterweight clearance height.
SWING_HEIGHT = 1.05  # m (sheet: counterweight clearance 1050 mm)

# Boom foot pin relative to the house frame (estimate from the machine's side view).
BOOM_FOOT = (0.15, 0.0, 0.95)  # -> 2.0 m above the ground, 0.15 m ahead of the swing axis

BOOM_LENGTH = 5.70  # m pin to pin (sheet "Reach boom 5.7 m")
BOOM_KNEE = (2.60, 0.75)  # (along, up) of the boom's bend relative to its pin line (estimate)
STICK_LENGTH = 2.90  # m pin to pin (sheet "R2.9")
BUCKET_TIP_RADIUS = 1.45  # m bucket pin to teeth (sheet: ~1.45-1.47 m)
BUCKET_WIDTH = 1.067  # m (thesis §2.2.2)

# Masses (kg) and centres of mass in the link frames (x along the link, z "up" of the link).
HOUSE_MASS = 9_000.0  # estimate: counterweight 4.2 t (sheet) + engine, pumps, cab, frame
HOUSE_COM = (-0.85, 0.0, 0.45)  # behind the swing axis (the counterweight dominates)
HOUSE_INERTIA = (9_000.0, 12_000.0, 16_000.0)  # kg m^2 about the house COM (estimate)
BOOM_MASS = 1_900.0  # estimate
BOOM_COM = (2.6, 0.0, 0.45)
BOOM_INERTIA = (300.0, 5_300.0, 5_300.0)
STICK_MASS = 1_000.0  # estimate
STICK_COM = (1.1, 0.0, 0.0)
STICK_INERTIA = (60.0, 750.0, 750.0)
BUCKET_MASS = 768.0  # thesis §2.2.2
BUCKET_COM = (0.65, 0.0, 0.20)
BUCKET_INERTIA = (120.0, 110.0, 160.0)
#: The lower structure (tracks, car body): the rest of the 21 t.
BASE_MASS = MACHINE_MASS - HOUSE_MASS - BOOM_MASS - STICK_MASS - BUCKET_MASS
BASE_COM = (0.0, 0.0, 0.55)

#: Joint ranges (rad).  Swing is continuous on a real machine; it is left unlimited here.  The boom,
#: stick and bucket ranges reproduce the machine's working envelope (max. reach at ground ~9.9 m,
#: max. cutting height ~9.4 m, digging depth ~6.7 m) with the lengths above; the bucket turns ~175°.
JOINT_RANGE = {
    "swing": (-math.inf, math.inf),
    "boom": (math.radians(-50.0), math.radians(60.0)),
    "stick": (math.radians(-158.0), math.radians(-32.0)),
    "bucket": (math.radians(-145.0), math.radians(30.0)),
}

#: Maximum joint rates (rad/s) at a full set-point.  Swing: 11.25 rpm (manufacturer's sheet: about 11 rpm).
#: Boom, stick, bucket: cylinder speed at full pump flow (sheet: 429 L/min from 2 pumps of 214.5) over
#: the bore area, turned into a link rate through the stroke/travel ratio: boom 2 x 120 mm bores with
#: both pumps -> 0.32 m/s, 1260 mm stroke for ~110° -> 0.45 rad/s; stick 140 mm bore, both pumps ->
#: 0.46 m/s, 1504 mm for ~126° -> 0.65 rad/s; bucket 120 mm bore, one pump -> 0.32 m/s, 1104 mm for
#: ~175° -> 0.9 rad/s.  (Cylinder lever arms vary along the stroke; these are the averages.)
MAX_RATE = {
    "swing": 11.25 * 2.0 * math.pi / 60.0,
    "boom": 0.45,
    "stick": 0.65,
    "bucket": 0.90,
}

#: Rate limit of the velocity reference (rad/s^2): how fast the spool/pump can change the flow.
MAX_ACCEL = {"swing": 1.2, "boom": 1.5, "stick": 2.5, "bucket": 5.0}

#: First-order lag of the hydraulic response (s): valve + pump displacement + oil compliance.
HYDRAULIC_TAU = {"swing": 0.25, "boom": 0.15, "stick": 0.12, "bucket": 0.10}

#: Joint torque limits (N m) = hydraulic relief.  Swing: 74 kN·m (sheet).  Boom: 2 cylinders of
#: 120 mm bore at 35 MPa (~0.79 MN) on a ~0.55 m lever.  Stick: ISO stick force ~107 kN at
#: stick + tip radius (~4.35 m).  Bucket: thesis' digging force 164.4 kN at the 1.45 m tip radius.
TORQUE_LIMIT = {"swing": 74e3, "boom": 430e3, "stick": 465e3, "bucket": 238e3}

#: Position-servo stiffness (N m/rad) and damping (N m s/rad) of the "hydraulic lock": each joint
#: tracks an integrated position reference with a PD law (see the env docstring).  Chosen as I w^2 and
#: 2 I w for each joint's typical reflected inertia I (swing ~1.3e5, boom ~1.2e5, stick ~1.2e4,
#: bucket ~4.4e2 kg m^2) with w = 15 rad/s (swing, boom), 25 (stick) and 40 (bucket); that keeps
#: w dt <= 0.17 and the explicit damping kv dt / I <= 0.33 at dt = 1/240 s.  (An oil column is
#: stiffer still - ~2-4e6 N m/rad at the bucket - but explicit integration bounds the gains.)
SERVO_KP = {"swing": 2.9e7, "boom": 2.7e7, "stick": 7.4e6, "bucket": 7.1e5}
SERVO_KV = {"swing": 3.9e6, "boom": 3.6e6, "stick": 6.0e5, "bucket": 3.5e4}

#: Joint armature (kg m^2): inertia that moves with a joint but is not in the link bodies - the stick and
#: bucket cylinders, the bucket linkage (H-link and guide link) and their oil columns, lumped and
#: reflected to the joint.  Rough magnitudes (a ~0.4 t bucket cylinder + linkage at ~1-1.5 m lever:
#: ~10^3 kg m^2; the stick cylinder ~0.6 t at ~1.8 m: ~2x10^3), not sheet values.  They also keep the
#: explicit servo damping stable: the diagonal estimate above (kv dt / I <= 0.33) ignores the coupling
#: of the arm's mass matrix M, and the true bound, the largest eigenvalue of dt M^-1 diag(kv), reached
#: 2.29 (> 2: unstable; a fast novice operator's session blew up to NaN) over 600 random arm poses
#: without armature; with these values it is <= 0.62 and w dt <= 0.17 (``tests/test_excavator.py``
#: checks the bound over random poses).
ARMATURE = {"swing": 0.0, "boom": 0.0, "stick": 2000.0, "bucket": 1000.0}

#: Bucket reference point used for the goal, the task reward and the bucket height: the teeth
#: (the "bucket tip" site), at ``BUCKET_TIP_RADIUS`` along the bucket's line.
BUCKET_TIP = (BUCKET_TIP_RADIUS, 0.0, 0.0)

# --------------------------------------------------------------------------------------------------
# Course (Fig. 2.2 / Table 2.5)
# --------------------------------------------------------------------------------------------------

#: Thesis Table 2.5, Vortex world coordinates (m).  Their difference has norm 9.96 m; the table's
#: "10.2 m" does not match its own coordinates, so we keep the vector (and thus 9.96 m).
THESIS_START = (-9.8, -144.1, 2.4)
THESIS_GOAL = (-2.0, -150.0, 0.5)

POLE_RADIUS = 0.04
POLE_TOP = 1.80  # m: top of the pole's capsule
POLE_MASS = 4.0
POLE_FOOT_SPREAD = 0.15  # m, radius of the 3 feet
BARREL_RADIUS = 0.29  # a 208 L (55 gal) drum: 584 mm diameter, 880 mm tall
BARREL_HEIGHT = 0.88
BARREL_MASS = 40.0  # an empty steel drum with some ballast
BARREL_FOOT_SPREAD = 0.24
BALL_RADIUS = 0.0335  # ITF tennis ball: 6.54-6.86 cm diameter, 56-59.4 g
BALL_MASS = 0.057
FOOT_RADIUS = 0.03
CRADLE_SPHERE_RADIUS = 0.015
CRADLE_SPREAD = 0.03


@dataclasses.dataclass(frozen=True)
class Obstacle:
    """One free body of the course: ``kind`` is "pole" or "barrel"; ``ball`` puts a tennis ball on a pole."""

    kind: str
    x: float
    y: float
    ball: bool = False

    def __post_init__(self):
        if self.kind not in ("pole", "barrel"):
            raise ValueError(f"Obstacle.kind: expected 'pole' or 'barrel', got {self.kind!r}")
        if self.ball and self.kind != "pole":
            raise ValueError("Obstacle.ball: only a pole can carry a tennis ball")


#: Start and goal lie on a circle of this radius about the swing axis (m) ...
ARC_RADIUS = 7.0
#: ... at +/- this azimuth (deg), so that their horizontal distance is the thesis' 9.78 m.
ARC_HALF_ANGLE_DEG = math.degrees(
    math.asin(math.hypot(THESIS_GOAL[0] - THESIS_START[0], THESIS_GOAL[1] - THESIS_START[1]) / (2 * ARC_RADIUS))
)


def _polar(radius: float, azimuth_deg: float) -> tuple[float, float]:
    a = math.radians(azimuth_deg)
    return radius * math.cos(a), radius * math.sin(a)


@dataclasses.dataclass(frozen=True)
class Course:
    """The manoeuvring task of thesis Fig. 2.2 / Table 2.5, re-expressed in the base frame.

    The thesis moves the bucket from (-9.8, -144.1, 2.4) to (-2, -150, 0.5) in the simulator's world
    frame: 7.8 m along x, -5.9 m along y and 1.9 m down.  The excavator's pose in that world is not
    published, so we place the two points where a machine of this size would work them: both 7.0 m
    from the swing axis, symmetric about the forward axis, the start 2.4 m and the goal 0.5 m above the
    ground.  That keeps the thesis' vertical drop (1.9 m) and the norm of its start-goal vector
    (9.96 m; horizontal 9.78 m) - a rigid motion of the thesis' points - and makes the task an 88.6°
    swing to the right while lowering the bucket ("arc swipe", the Vortex scene's name).

    Obstacles (Fig. 2.2: poles, some with a tennis ball resting on top, and barrels) are placed so that
    both careless paths hit something: the swing along the 7 m arc while lowering the bucket linearly,
    and the straight (chord) line from start to goal.  A path that first lifts the bucket above ~2.5 m,
    swings, and lowers it at the goal touches nothing; the barrels flank the goal 1.3 m before and after
    it along the arc and 1.5 m before it on the chord.
    """

    start: tuple[float, float, float] = (*_polar(ARC_RADIUS, ARC_HALF_ANGLE_DEG), THESIS_START[2])
    goal: tuple[float, float, float] = (*_polar(ARC_RADIUS, -ARC_HALF_ANGLE_DEG), THESIS_GOAL[2])
    #: Bucket angle at the start: elevation of the pin-to-teeth line (rad); teeth pointing down.
    start_bucket_elevation: float = math.radians(-75.0)
    obstacles: tuple[Obstacle, ...] = (
        Obstacle("pole", *_polar(7.0, 12.0), ball=True),
        Obstacle("pole", *_polar(7.0, -8.0), ball=True),
        Obstacle("pole", *_polar(5.03, 5.0)),
        Obstacle("pole", *_polar(5.33, -20.0)),
        Obstacle("barrel", *_polar(7.0, -33.7)),
        Obstacle("barrel", *_polar(7.0, -55.0)),
        Obstacle("barrel", 5.01, -3.40),
    )

    @property
    def poles(self) -> tuple[Obstacle, ...]:
        return tuple(o for o in self.obstacles if o.kind == "pole")

    @property
    def barrels(self) -> tuple[Obstacle, ...]:
        return tuple(o for o in self.obstacles if o.kind == "barrel")

    @property
    def start_goal_distance(self) -> float:
        return math.dist(self.start, self.goal)


def ball_rest_height() -> float:
    """Height of a tennis ball's centre resting in the cradle on top of a pole.

    The cradle is 3 small spheres (radius ``CRADLE_SPHERE_RADIUS``) centred at the pole's top, at
    ``CRADLE_SPREAD`` from its axis; the ball touches all three.
    """
    d = BALL_RADIUS + CRADLE_SPHERE_RADIUS
    return POLE_TOP + math.sqrt(d * d - CRADLE_SPREAD**2)

"""MJCF of the excavator and its course, generated from :mod:`.spec` (``python -m jaxprior.envs.excavator.mjcf``).

Generated rather than hand-written so that the model, the analytic kinematics and the course layout
share one set of numbers.  Design points (see :mod:`.spec` for the sources of the numbers):

* **Bodies.**  The undercarriage is welded to the world (geoms of the world body: two track capsules).
  ``house`` turns on the ``swing`` hinge (+z); ``boom``, ``stick`` and ``bucket`` are hinges about -y.
  Each moving link has an explicit mass, centre of mass and inertia.  Every pole, barrel and tennis
  ball is a free body.
* **Only primitive collisions that MJX implements cheaply**: plane, capsule and sphere (MJX has no
  box-cylinder or cylinder-mesh collision, and boxes cost GJK-style convex tests).  The bucket is three
  capsules across its width (shell, middle, lip); the boom's outer segment and the stick are capsules;
  poles and barrels are upright capsules standing on three spherical feet (a capsule alone would
  balance on its round end); a tennis ball sits in a cradle of three small spheres on top of its pole.
* **Collision filter** (``contype``/``conaffinity`` bits; a pair is tested when
  ``(ct1 & ca2) | (ct2 & ca1)`` is non-zero, and MJX tests every such pair at every step):

  ===========  ==========  ==============================================
  group        bit (ct)    collides with (ca)
  ===========  ==========  ==============================================
  ground       1           (declared by the others)
  arm          2           ground, course objects; the bucket also machine
  machine      4           (declared by the bucket)
  objects      8           ground (poles, barrels, balls)
  feet         16          ground
  cradle       32          (declared by the balls)
  ===========  ==========  ==============================================

  So the checked pairs are exactly: arm-ground (environment collisions), arm-object (touches,
  equipment collisions), bucket-tracks/house (bucket self-contact), object-ground, feet-ground and
  ball-cradle; a ball and the cradle of *another* pole are excluded.  Object-object contacts (a falling
  pole hitting a barrel) are not simulated - a deliberate speed trade-off.  The boom's inner segment
  and the counterweight are visual only: they cannot reach the ground or the course.
* **Actuation**: one position servo per joint (``kp``, ``kv`` from :data:`spec.SERVO_KP`/``KV``)
  driven by the env's hydraulic model; gravity on the arm is compensated *through the actuators*
  (``gravcomp`` + ``actuatorgravcomp``), so the joint torque (``qfrc_actuator``) that the engine model
  reads includes the load-holding torque, and the joint torque limits (hydraulic relief,
  ``actuatorfrcrange``) apply to the total.
* **Numerics**: ``dt = 1/240`` s (4 substeps per 60 Hz control step), semi-implicit Euler, Newton
  solver with one iteration (6 line-search steps) per substep - warm-started at 240 Hz this is the
  usual MJX trade-off, and it compiles ~1/3 faster than a solver loop - and pyramidal friction cones.
  The servo gains and the joint armature (:data:`spec.ARMATURE`) keep the largest eigenvalue of
  ``dt M^-1 diag(kv)`` <= 0.62 and ``w dt <= 0.17`` over the arm's poses, so the explicit servo damping is
  stable without ``implicitfast``.  We avoid ``implicitfast`` (and Euler's implicit
  joint damping, ``eulerdamp``; no joint has passive damping) on purpose: each adds a second,
  *independent* dense Cholesky factorisation per physics step, and on a 2-core CPU two concurrent
  batched LAPACK Cholesky calls under ``vmap`` can deadlock XLA's CPU thread pool (observed with
  jaxlib 0.10: every pool thread parked in ``ParallelBatchMap``).  With Euler the factorisations of a
  step are sequential (mass matrix, then the solver's Hessian).
"""

from __future__ import annotations

import math
import sys

from jaxprior.envs.excavator import spec

GROUND, ARM, MACHINE, OBJECT, FOOT, CRADLE = 1, 2, 4, 8, 16, 32
TIMESTEP = 1.0 / 240.0


def _f(*xs) -> str:
    return " ".join(f"{x:.6g}" for x in xs)


def _inertial(mass, com, diag) -> str:
    return f'<inertial pos="{_f(*com)}" mass="{mass:.6g}" diaginertia="{_f(*diag)}"/>'


def _cap(name, p0, p1, radius, ct, ca, rgba, extra="") -> str:
    return (
        f'<geom name="{name}" type="capsule" fromto="{_f(*p0, *p1)}" size="{radius:.6g}" '
        f'contype="{ct}" conaffinity="{ca}" rgba="{rgba}" {extra}/>'
    )


def _joint(name, axis, rng) -> str:
    lo, hi = rng
    limited = math.isfinite(lo) and math.isfinite(hi)
    lim = f'limited="true" range="{lo:.6g} {hi:.6g}"' if limited else 'limited="false"'
    tau = spec.TORQUE_LIMIT[name]
    return (
        f'<joint name="{name}" type="hinge" axis="{_f(*axis)}" {lim} actuatorgravcomp="true" '
        f'actuatorfrclimited="true" actuatorfrcrange="{-tau:.6g} {tau:.6g}" damping="0" armature="{spec.ARMATURE[name]:.6g}"/>'
    )


def _feet(prefix, spread) -> list[str]:
    out = []
    for i in range(3):
        a = 2 * math.pi * i / 3
        out.append(
            f'<geom name="{prefix}_foot{i}" type="sphere" size="{spec.FOOT_RADIUS:.6g}" '
            f'pos="{_f(spread * math.cos(a), spread * math.sin(a), spec.FOOT_RADIUS)}" '
            f'contype="{FOOT}" conaffinity="{GROUND}" mass="0" rgba="0.2 0.2 0.2 1"/>'
        )
    return out


def _pole(i, ob) -> str:
    r = spec.POLE_RADIUS
    z0 = 2 * spec.FOOT_RADIUS + r
    z1 = spec.POLE_TOP - r
    lines = [
        f'<body name="pole{i}" pos="{_f(ob.x, ob.y, 0.0)}">',
        '<freejoint/>',
        _inertial(spec.POLE_MASS, (0, 0, 0.7), (1.0, 1.0, 0.01)),
        _cap(f"pole{i}", (0, 0, z0), (0, 0, z1), r, OBJECT, GROUND, "1 0.45 0 1", 'mass="0"'),
        *_feet(f"pole{i}", spec.POLE_FOOT_SPREAD),
    ]
    if ob.ball:
        for k in range(3):
            a = 2 * math.pi * k / 3 + math.pi / 6
            lines.append(
                f'<geom name="pole{i}_cradle{k}" type="sphere" size="{spec.CRADLE_SPHERE_RADIUS:.6g}" '
                f'pos="{_f(spec.CRADLE_SPREAD * math.cos(a), spec.CRADLE_SPREAD * math.sin(a), spec.POLE_TOP)}" '
                f'contype="{CRADLE}" conaffinity="0" mass="0" rgba="0.3 0.3 0.3 1"/>'
            )
    lines.append("</body>")
    return "\n".join(lines)


def _barrel(i, ob) -> str:
    r = spec.BARREL_RADIUS
    z0 = 2 * spec.FOOT_RADIUS + r
    z1 = spec.BARREL_HEIGHT - r
    m = spec.BARREL_MASS
    ixx = m * (3 * r * r + spec.BARREL_HEIGHT**2) / 12
    izz = 0.5 * m * r * r
    return "\n".join(
        [
            f'<body name="barrel{i}" pos="{_f(ob.x, ob.y, 0.0)}">',
            "<freejoint/>",
            _inertial(m, (0, 0, spec.BARREL_HEIGHT / 2), (ixx, ixx, izz)),
            _cap(f"barrel{i}", (0, 0, z0), (0, 0, z1), r, OBJECT, GROUND, "0.1 0.35 0.8 1", 'mass="0"'),
            *_feet(f"barrel{i}", spec.BARREL_FOOT_SPREAD),
            "</body>",
        ]
    )


def _ball(i, ob) -> str:
    r, m = spec.BALL_RADIUS, spec.BALL_MASS
    i_s = 2.0 / 3.0 * m * r * r  # thin-walled sphere
    return "\n".join(
        [
            f'<body name="ball{i}" pos="{_f(ob.x, ob.y, spec.ball_rest_height())}">',
            "<freejoint/>",
            _inertial(m, (0, 0, 0), (i_s, i_s, i_s)),
            f'<geom name="ball{i}" type="sphere" size="{r:.6g}" contype="{OBJECT}" '
            f'conaffinity="{GROUND | CRADLE}" mass="0" rgba="0.8 1 0.1 1"/>',
            "</body>",
        ]
    )


def excavator_xml(course: spec.Course | None = None) -> str:
    """The MJCF (a string) of the excavator with ``course`` (default :class:`spec.Course`)."""
    course = course or spec.Course()
    arm_ca = GROUND | OBJECT
    bucket_ca = GROUND | OBJECT | MACHINE
    half_w = spec.BUCKET_WIDTH / 2
    tr = spec.TRACK_RADIUS
    th = spec.TRACK_LENGTH / 2 - tr
    g = spec.TRACK_GAUGE / 2
    kx, kz = spec.BOOM_KNEE
    L1, L2, L3 = spec.BOOM_LENGTH, spec.STICK_LENGTH, spec.BUCKET_TIP_RADIUS

    def bucket_cap(name, x, z, r, rgba):
        return _cap(name, (x, -(half_w - r), z), (x, half_w - r, z), r, ARM, bucket_ca, rgba, 'mass="0"')

    acts = "\n".join(
        f'<position name="{j}" joint="{j}" kp="{spec.SERVO_KP[j]:.6g}" kv="{spec.SERVO_KV[j]:.6g}" ctrllimited="false"/>'
        for j in spec.JOINTS
    )
    poles = [o for o in course.obstacles if o.kind == "pole"]
    barrels = [o for o in course.obstacles if o.kind == "barrel"]
    ball_poles = [i for i, o in enumerate(poles) if o.ball]
    objects = [_pole(i, o) for i, o in enumerate(poles)]
    objects += [_barrel(i, o) for i, o in enumerate(barrels)]
    objects += [_ball(b, poles[i]) for b, i in enumerate(ball_poles)]
    excludes = [
        f'<exclude body1="ball{b}" body2="pole{i}"/>'
        for b, own in enumerate(ball_poles)
        for i in ball_poles
        if i != own
    ]
    gx, gy, gz = course.goal
    sx, sy, sz = course.start
    return f"""<mujoco model="excavator_cat320_class">
<compiler angle="radian" autolimits="true"/>
<option timestep="{TIMESTEP:.10g}" integrator="Euler" solver="Newton" iterations="1"
        ls_iterations="6" cone="pyramidal" gravity="0 0 -9.81"><flag eulerdamp="disable"/></option>
<visual><global offwidth="640" offheight="480"/></visual>
<default><geom friction="0.8 0.005 0.0001" solref="0.02 1" solimp="0.9 0.95 0.001"/></default>
<worldbody>
<light pos="0 0 20" dir="0 0 -1" directional="true"/>
<geom name="ground" type="plane" size="0 0 1" contype="{GROUND}" conaffinity="0" rgba="0.55 0.5 0.4 1"/>
{_cap("track_left", (-th, g, tr), (th, g, tr), tr, MACHINE, 0, "0.15 0.15 0.15 1")}
{_cap("track_right", (-th, -g, tr), (th, -g, tr), tr, MACHINE, 0, "0.15 0.15 0.15 1")}
<site name="start" pos="{_f(sx, sy, sz)}" size="0.08" rgba="0 0 1 0.5"/>
<site name="goal" pos="{_f(gx, gy, gz)}" size="0.15" rgba="0 1 0 0.5"/>
<body name="house" pos="0 0 {spec.SWING_HEIGHT:.6g}" gravcomp="1">
{_joint("swing", (0, 0, 1), spec.JOINT_RANGE["swing"])}
{_inertial(spec.HOUSE_MASS, spec.HOUSE_COM, spec.HOUSE_INERTIA)}
{_cap("house_front", (0.6, -0.8, 0.55), (0.6, 0.8, 0.55), 0.55, MACHINE, 0, "0.95 0.75 0.1 1", 'mass="0"')}
{_cap("cab", (0.75, 0.8, 0.5), (0.75, 0.8, 1.41), 0.5, MACHINE, 0, "0.95 0.75 0.1 1", 'mass="0"')}
{_cap("counterweight", (-2.2, -0.79, 0.6), (-2.2, 0.79, 0.6), 0.6, 0, 0, "0.3 0.3 0.3 1", 'mass="0"')}
<body name="boom" pos="{_f(*spec.BOOM_FOOT)}" gravcomp="1">
{_joint("boom", (0, -1, 0), spec.JOINT_RANGE["boom"])}
{_inertial(spec.BOOM_MASS, spec.BOOM_COM, spec.BOOM_INERTIA)}
{_cap("boom_inner", (0, 0, 0), (kx, 0, kz), 0.28, 0, 0, "0.95 0.75 0.1 1", 'mass="0"')}
{_cap("boom_outer", (kx, 0, kz), (L1, 0, 0), 0.28, ARM, arm_ca, "0.95 0.75 0.1 1", 'mass="0"')}
<site name="boom_tip" pos="{_f(L1, 0, 0)}" size="0.05"/>
<body name="stick" pos="{_f(L1, 0, 0)}" gravcomp="1">
{_joint("stick", (0, -1, 0), spec.JOINT_RANGE["stick"])}
{_inertial(spec.STICK_MASS, spec.STICK_COM, spec.STICK_INERTIA)}
{_cap("stick", (0.15, 0, 0), (L2 - 0.15, 0, 0), 0.2, ARM, arm_ca, "0.95 0.75 0.1 1", 'mass="0"')}
<site name="stick_tip" pos="{_f(L2, 0, 0)}" size="0.05"/>
<body name="bucket" pos="{_f(L2, 0, 0)}" gravcomp="1">
{_joint("bucket", (0, -1, 0), spec.JOINT_RANGE["bucket"])}
{_inertial(spec.BUCKET_MASS, spec.BUCKET_COM, spec.BUCKET_INERTIA)}
{bucket_cap("bucket_shell", 0.60, 0.25, 0.38, "0.4 0.4 0.4 1")}
{bucket_cap("bucket_mid", 1.05, 0.12, 0.22, "0.4 0.4 0.4 1")}
{bucket_cap("bucket_lip", L3 - 0.07, 0.0, 0.07, "0.3 0.3 0.3 1")}
<site name="bucket_tip" pos="{_f(*spec.BUCKET_TIP)}" size="0.05" rgba="1 0 0 1"/>
</body>
</body>
</body>
</body>
{chr(10).join(objects)}
</worldbody>
<contact>
{chr(10).join(excludes)}
</contact>
<actuator>
{acts}
</actuator>
</mujoco>
"""


def main(argv=None) -> int:
    """Write the generated MJCF to the path given (or stdout), e.g. to open it in MuJoCo's viewer."""
    argv = sys.argv[1:] if argv is None else argv
    xml = excavator_xml()
    if argv:
        with open(argv[0], "w") as f:
            f.write(xml)
    else:
        sys.stdout.write(xml)
    return 0


if __name__ == "__main__":
    sys.exit(main())

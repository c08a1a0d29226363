"""The gait table of STRIDE's eight behaviours (thesis §4.5.1): :data:`BEHAVIOURS` in the Order-1 curriculum
order, :class:`GaitParams` (interpretable gait parameters; how each is used is told in
:mod:`jaxprior.stride.motion.motions`) and :data:`GAITS`, one parameter set per behaviour.
"""

from __future__ import annotations

import dataclasses

from jaxprior.core.config import field, validate

#: The eight behaviours of thesis §4.5.1, in the thesis' Order-1 curriculum order (root = Run).
BEHAVIOURS: tuple[str, ...] = (
    "Run",
    "Jaunty-Walk",
    "Stomp-Walk",
    "Crouch-Walk",
    "Limp-Walk",
    "Stoop-Walk",
    "Joyful-Walk",
    "Walk",
)




@dataclasses.dataclass(frozen=True)
class GaitParams:
    """Interpretable parameters of a procedural gait (see the module docstring for how each is used)."""

    cadence: float = field(1.8, doc="Steps per second; two steps make one gait cycle.", low=0.5, high=4.0)
    stride_length: float = field(
        0.9,
        doc="Distance travelled per gait cycle (two steps), m; speed = stride_length * cadence / 2.",
        low=0.0,
        high=3.0,
    )
    duty_factor: float = field(
        0.62,
        doc="Fraction of its cycle a foot is on the ground: > 0.5 double support (walk), < 0.5 flight (run).",
        low=0.2,
        high=0.85,
    )
    knee_flexion: float = field(
        0.2,
        doc="Least knee bend of a stance leg (rad); sets the root height, so larger values crouch.",
        low=0.04,
        high=1.6,
    )
    foot_clearance: float = field(
        0.08, doc="Apex height of the swing foot above its ground contact (m).", low=0.0, high=0.5
    )
    swing_apex: float = field(
        0.5,
        doc="Where in the swing the foot is highest (fraction of the swing); < 0.5 lifts the heel early.",
        low=0.3,
        high=0.7,
    )
    step_width: float = field(
        0.2, doc="Lateral distance between the left and right foot tracks (m).", low=0.0, high=0.5
    )
    foot_forward: float = field(
        0.02, doc="Forward offset of the planted foot from below the hip at mid-stance (m).", low=-0.3, high=0.3
    )
    torso_pitch: float = field(0.05, doc="Forward lean of the torso, the root body (rad).", low=-0.5, high=1.2)
    pelvis_pitch: float = field(
        0.1, doc="Forward tilt of the pelvis (rad); abdomen_y takes the difference to torso_pitch.", low=-0.5, high=0.8
    )
    vertical_bounce: float = field(
        0.0,
        doc="Extra vertical oscillation of the root at step frequency on top of the stance-leg arc (m).",
        low=0.0,
        high=0.15,
    )
    lateral_sway: float = field(
        0.02, doc="Amplitude of the root's sideways shift over the stance foot (m).", low=0.0, high=0.15
    )
    pelvis_twist: float = field(
        0.08, doc="Amplitude of pelvis yaw (abdomen_z) bringing the leading leg's hip forward (rad).", low=0.0, high=0.6
    )
    torso_roll: float = field(
        0.0, doc="Amplitude of the torso rocking towards the stance leg (rad).", low=0.0, high=0.4
    )
    arm_swing: float = field(
        0.3, doc="Amplitude of the upper arms' fore-aft swing, opposite to the same-side leg (rad).", low=0.0, high=1.2
    )
    arm_forward: float = field(
        0.15, doc="Mean forward angle of the upper arms from hanging down (rad).", low=-0.5, high=1.5
    )
    arm_abduction: float = field(0.2, doc="Sideways raise of the upper arms (rad).", low=0.0, high=1.2)
    elbow_flexion: float = field(
        0.6,
        doc="Mean elbow bend from a straight arm (rad); the model's elbow allows about 0.34..2.78.",
        low=0.34,
        high=2.78,
    )
    asymmetry: float = field(
        0.0,
        doc="Impairment of the right leg, 0 = none .. 1 = strong limp (short stance, low swing, short step, lean).",
        low=0.0,
        high=1.0,
    )

    def __post_init__(self):
        validate(self)

    @property
    def speed(self) -> float:
        """Forward speed of the root, m/s."""
        return self.stride_length * self.cadence / 2.0

    @property
    def period(self) -> float:
        """Seconds per gait cycle (two steps)."""
        return 2.0 / self.cadence


#: One preset per behaviour.  The numbers are ours (no values are given in the thesis); they are set so
#: that the styles differ in the ways their names say and no preset hits a joint limit of the legs.
GAITS: dict[str, GaitParams] = {
    "Walk": GaitParams(),
    "Run": GaitParams(
        cadence=2.8,
        stride_length=1.5,
        duty_factor=0.36,
        knee_flexion=0.3,
        foot_clearance=0.22,
        swing_apex=0.38,
        step_width=0.14,
        foot_forward=0.04,
        torso_pitch=0.15,
        pelvis_pitch=0.02,
        vertical_bounce=0.025,
        lateral_sway=0.01,
        pelvis_twist=0.12,
        arm_swing=0.55,
        arm_forward=0.35,
        arm_abduction=0.2,
        elbow_flexion=1.5,
    ),
    "Jaunty-Walk": GaitParams(
        cadence=2.1,
        stride_length=0.95,
        duty_factor=0.58,
        knee_flexion=0.25,
        foot_clearance=0.13,
        swing_apex=0.45,
        step_width=0.18,
        torso_pitch=-0.04,
        pelvis_pitch=-0.08,
        vertical_bounce=0.04,
        lateral_sway=0.035,
        pelvis_twist=0.18,
        torso_roll=0.08,
        arm_swing=0.45,
        arm_forward=0.2,
        arm_abduction=0.25,
        elbow_flexion=0.9,
    ),
    "Stomp-Walk": GaitParams(
        cadence=1.4,
        stride_length=0.85,
        duty_factor=0.62,
        knee_flexion=0.3,
        foot_clearance=0.24,
        swing_apex=0.42,
        step_width=0.26,
        torso_pitch=0.12,
        pelvis_pitch=0.0,
        vertical_bounce=0.015,
        lateral_sway=0.05,
        pelvis_twist=0.05,
        torso_roll=0.12,
        arm_swing=0.15,
        arm_forward=0.1,
        arm_abduction=0.35,
        elbow_flexion=1.2,
    ),
    "Crouch-Walk": GaitParams(
        cadence=1.7,
        stride_length=0.75,
        duty_factor=0.65,
        knee_flexion=1.0,
        foot_clearance=0.07,
        swing_apex=0.5,
        step_width=0.24,
        foot_forward=0.06,
        torso_pitch=0.35,
        pelvis_pitch=0.2,
        vertical_bounce=0.01,
        lateral_sway=0.02,
        pelvis_twist=0.06,
        arm_swing=0.2,
        arm_forward=0.45,
        arm_abduction=0.25,
        elbow_flexion=1.3,
    ),
    "Limp-Walk": GaitParams(
        cadence=1.5,
        stride_length=0.7,
        duty_factor=0.66,
        knee_flexion=0.25,
        foot_clearance=0.07,
        swing_apex=0.5,
        step_width=0.24,
        torso_pitch=0.08,
        pelvis_pitch=-0.02,
        vertical_bounce=0.02,
        lateral_sway=0.04,
        pelvis_twist=0.06,
        arm_swing=0.2,
        arm_forward=0.15,
        arm_abduction=0.3,
        elbow_flexion=0.7,
        asymmetry=0.7,
    ),
    "Stoop-Walk": GaitParams(
        cadence=1.7,
        stride_length=0.7,
        duty_factor=0.64,
        knee_flexion=0.45,
        foot_clearance=0.07,
        swing_apex=0.5,
        step_width=0.22,
        foot_forward=0.08,
        torso_pitch=0.75,
        pelvis_pitch=0.3,
        vertical_bounce=0.01,
        lateral_sway=0.02,
        pelvis_twist=0.05,
        arm_swing=0.15,
        arm_forward=0.7,
        arm_abduction=0.15,
        elbow_flexion=0.8,
    ),
    "Joyful-Walk": GaitParams(
        cadence=2.3,
        stride_length=1.0,
        duty_factor=0.55,
        knee_flexion=0.3,
        foot_clearance=0.15,
        swing_apex=0.45,
        step_width=0.18,
        torso_pitch=-0.06,
        pelvis_pitch=-0.1,
        vertical_bounce=0.05,
        lateral_sway=0.03,
        pelvis_twist=0.15,
        torso_roll=0.06,
        arm_swing=0.7,
        arm_forward=0.55,
        arm_abduction=0.45,
        elbow_flexion=1.0,
    ),
}


def canonical_behaviour(behaviour: str) -> str:
    """Map ``"jaunty_walk"``, ``"Jaunty-Walk"``, ``"jaunty walk"`` ... to the name in :data:`BEHAVIOURS`."""
    key = behaviour.lower().replace("_", "-").replace(" ", "-")
    for b in BEHAVIOURS:
        if b.lower() == key:
            return b
    raise ValueError(f"unknown behaviour {behaviour!r}; expected one of {BEHAVIOURS}")

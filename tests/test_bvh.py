"""BVH parsing, skeleton kinematics, writing and retargeting onto the humanoid."""

import numpy as np
import pytest

from jaxprior.envs import humanoid
from jaxprior.stride.motion import bvh, retarget
from jaxprior.stride.motion.clip import make_clip
from jaxprior.stride.motion import motions
from jaxprior.envs import rotations as rot


@pytest.fixture(scope="module")
def rich_clip():
    """A walk with every hinge (hip_z, abdomen, shoulders ... included) moved off the gait by a smooth
    wave, so the round trip exercises all 17 angles."""
    clip = motions.generate("Walk", 1.2, 30.0)
    jp = np.asarray(clip.joint_pos, np.float64).copy()
    t = np.arange(clip.num_frames) / clip.fps
    phases = np.random.default_rng(0).uniform(0, 2 * np.pi, humanoid.NUM_JOINTS)
    jp += 0.15 * np.sin(2 * np.pi * 0.7 * t[:, None] + phases[None])
    jp = np.clip(jp, humanoid.JOINT_LOWER + 0.02, humanoid.JOINT_UPPER - 0.02)
    return make_clip(clip.root_pos, clip.root_quat, jp, clip.fps, "rich")


SMALL = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Zrotation Xposition Yrotation Yposition Xrotation Zposition
  JOINT Leg
  {
    OFFSET 0 -10 0
    CHANNELS 4 Xrotation Yposition Zrotation Yrotation
    End Site
    {
      OFFSET 0 -5 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
0 1 0 2 0 3 0 -10 0 0
90 0 0 0 0 0 90 -20 0 0
"""


def test_parse_any_channel_order_and_forward_kinematics(tmp_path):
    path = tmp_path / "small.bvh"
    path.write_text(SMALL)
    m = bvh.parse_bvh(path)
    assert m.names == ("Hips", "Leg") and m.num_frames == 2 and m.fps == 2.0
    assert m.joints[0].channels == ("Zrotation", "Xposition", "Yrotation", "Yposition", "Xrotation", "Zposition")
    assert m.joints[1].parent == 0 and len(m.joints[1].end_sites) == 1
    pos, mats = bvh.bvh_forward_kinematics(m)
    # frame 0: root at (1, 2, 3), no rotation; the leg hangs 10 below
    np.testing.assert_allclose(pos[0], [[1, 2, 3], [1, -8, 3]], atol=1e-9)
    # frame 1: root turned 90° about z, the Leg's Yposition channel replaces its offset's y (-20):
    # R_z(90°) (0, -20, 0) = (20, 0, 0); the leg's own rotation R_x(90°) R_z(... ) composes after it
    np.testing.assert_allclose(pos[1, 1], [20, 0, 0], atol=1e-9)
    want = rot.euler_to_mat(np.radians([90.0]), "z") @ rot.euler_to_mat(np.radians([90.0, 0.0, 0.0]), "xzy")
    np.testing.assert_allclose(mats[1, 1], want, atol=1e-9)


def test_format_and_parse_round_trip_preserves_everything(tmp_path):
    m = bvh.parse_bvh_text(SMALL, "small")
    again = bvh.parse_bvh_text(bvh.format_bvh(m), "again")
    assert again.names == m.names and again.frame_time == m.frame_time
    for a, b in zip(m.joints, again.joints, strict=True):
        assert a.channels == b.channels and a.parent == b.parent
        np.testing.assert_allclose(a.offset, b.offset)
        assert len(a.end_sites) == len(b.end_sites)
    np.testing.assert_allclose(again.frames, m.frames)


@pytest.mark.parametrize(
    "text, line, message",
    [
        (SMALL.replace("Yrotation Yposition", "Yrotation Wobble"), 5, "expected a channel name"),
        (SMALL.replace("OFFSET 0 -10 0", "OFFSET 0 ten 0"), 8, "expected OFFSET y \\(a number\\), got 'ten'"),
        (
            SMALL.replace("90 0 0 0 0 0 90 -20 0 0", "90 0 0 0 0 0 90 -20 0"),
            20,
            "expected 10 channel values in frame 1, got 9",
        ),
        (SMALL.replace("Frames: 2", "Frames: 3"), 20, "expected 3 frames"),
        (SMALL.replace("Frame Time: 0.5", "Frame Time: -1"), 18, "positive frame time"),
        (SMALL.replace("JOINT Leg", "BONE Leg"), 6, "expected JOINT, End Site or '}'"),
        (SMALL.replace("MOTION", "MOTIONS"), 20, "expected a MOTION section"),
        (SMALL.replace("0 1 0 2 0 3 0 -10 0 0", "0 1 0 2 0 x 0 -10 0 0"), 19, "expected numbers in frame 0, got 'x'"),
    ],
)
def test_errors_name_file_and_line(tmp_path, text, line, message):
    path = tmp_path / "bad.bvh"
    path.write_text(text)
    with pytest.raises(bvh.BVHError, match=f"{path}:{line}: .*{message}"):
        bvh.parse_bvh(path)


def test_clip_to_bvh_writes_a_lafan1_skeleton(tmp_path, rich_clip):
    path = bvh.write_bvh(rich_clip, tmp_path / "walk.bvh")
    m = bvh.parse_bvh(path)
    assert m.names == tuple(retarget.LAFAN1_JOINT_MAP.values()) and len(m.names) == 22
    assert m.joints[0].channels[:3] == ("Xposition", "Yposition", "Zposition")
    assert all(len(j.channels) == 3 for j in m.joints[1:])
    assert m.num_frames == rich_clip.num_frames and m.fps == pytest.approx(30.0)
    # centimetres, Y up: the Hips start about a metre up in +Y and walk along +Z
    pos, _ = bvh.bvh_forward_kinematics(m)
    hips = pos[:, m.index("Hips")]
    assert 70 < hips[0, 1] < 110
    # every BVH joint sits on its humanoid landmark (Y-up cm -> Z-up m is (x, y, z) -> (z, x, y) / 100)
    kin = humanoid.tree_kinematics_host(np.asarray(rich_clip.qpos()))
    for role, name in retarget.LAFAN1_JOINT_MAP.items():
        np.testing.assert_allclose(
            pos[:, m.index(name)][:, [2, 0, 1]] / 100.0, retarget._landmark_world(kin, role), atol=2e-5, err_msg=role
        )
    np.testing.assert_allclose(
        pos[:, m.index("LeftFoot")][:, [2, 0, 1]] / 100.0, kin.ee_pos[:, humanoid.END_EFFECTORS.index("left_foot")], atol=2e-5
    )


def _compare(back, clip, *, joint_tol=1e-3, root_tol=1e-3):
    np.testing.assert_allclose(np.asarray(back.joint_pos), np.asarray(clip.joint_pos), atol=joint_tol)
    np.testing.assert_allclose(np.asarray(back.root_pos), np.asarray(clip.root_pos), atol=root_tol)
    np.testing.assert_allclose(
        np.abs(np.sum(np.asarray(back.root_quat) * np.asarray(clip.root_quat), -1)), 1.0, atol=1e-6
    )


def test_round_trip_recovers_angles_and_root_path(tmp_path, rich_clip):
    path = bvh.write_bvh(rich_clip, tmp_path / "rich.bvh")
    back = retarget.retarget(bvh.parse_bvh(path), retarget.RetargetConfig(ground=False))
    assert back.fps == pytest.approx(30.0) and back.name == "rich"
    _compare(back, rich_clip)


def test_round_trip_with_other_actor_units_axes_and_joint_frames(tmp_path, rich_clip):
    # A 1.3x larger actor in millimetres, XZY Euler order, and every joint's axes turned arbitrarily
    # (like LAFAN1's bone-aligned frames): positions are unchanged, so the retarget must be too,
    # with the root path scaled back by the leg-length ratio.
    rng = np.random.default_rng(1)
    rest = {r: rot.euler_to_mat(rng.uniform(-3, 3, 3), "zyx") for r in retarget.LAFAN1_PARENTS}
    motion = retarget.clip_to_bvh(rich_clip, units_per_metre=1000.0, scale=1.3, rotation_order="XZY", rest_rotations=rest)
    path = bvh.write_bvh(motion, tmp_path / "big.bvh")
    m = bvh.parse_bvh(path)
    assert m.joints[1].channels == ("Xrotation", "Zrotation", "Yrotation")
    back = retarget.retarget(m, retarget.RetargetConfig(units_per_metre=1000.0, ground=False))
    _compare(back, rich_clip)
    # without scaling, the hips follow the 1.3x larger actor's path
    unscaled = retarget.retarget(m, retarget.RetargetConfig(units_per_metre=1000.0, ground=False, scale_to_humanoid=False))

    def hips(c):
        return retarget._landmark_world(humanoid.tree_kinematics_host(np.asarray(c.qpos())), "hips")

    np.testing.assert_allclose(hips(unscaled), 1.3 * hips(rich_clip), atol=1e-4)
    np.testing.assert_allclose(unscaled.joint_pos, rich_clip.joint_pos, atol=1e-3)


def test_z_up_files_and_ground_alignment(tmp_path):
    clip = motions.generate("Crouch-Walk", 1.0, 30.0)
    motion = retarget.clip_to_bvh(clip, up_axis="z")
    lifted = bvh.BVHMotion(motion.joints, motion.frames.copy(), motion.frame_time, "lifted")
    lifted.frames[:, 2] += 25.0  # the actor floats 25 cm above the ground
    back = retarget.retarget(lifted, retarget.RetargetConfig(up_axis="z"))
    _compare(back, clip)  # ground alignment puts the feet back on the floor
    floating = retarget.retarget(lifted, retarget.RetargetConfig(up_axis="z", ground=False))
    assert np.asarray(floating.root_pos)[:, 2].mean() == pytest.approx(
        np.asarray(clip.root_pos)[:, 2].mean() + 0.25, abs=1e-4
    )


def test_load_clip_slices_and_resamples(tmp_path, rich_clip):
    path = bvh.write_bvh(rich_clip, tmp_path / "rich.bvh")
    cut = retarget.load_clip(path, retarget.RetargetConfig(ground=False, fps=humanoid.CONTROL_FPS), seconds=(0.2, 0.8))
    assert cut.fps == pytest.approx(humanoid.CONTROL_FPS) and 0.6 - 1 / cut.fps - 1e-9 <= cut.duration <= 0.6 + 1e-9
    np.testing.assert_allclose(cut.joint_pos[0], rich_clip.joint_pos[6], atol=1e-3)
    with pytest.raises(ValueError, match="outside the file"):
        retarget.load_clip(path, seconds=(0.5, 9.0))


def test_retarget_names_a_missing_joint(tmp_path, rich_clip):
    motion = retarget.clip_to_bvh(rich_clip, joint_map={**retarget.LAFAN1_JOINT_MAP, "left_toe": "LeftToeBase"})
    path = bvh.write_bvh(motion, tmp_path / "renamed.bvh")
    with pytest.raises(KeyError, match="needs joint 'LeftToe' for role 'left_toe'"):
        retarget.retarget(bvh.parse_bvh(path))
    renamed = retarget.retarget(
        bvh.parse_bvh(path), retarget.RetargetConfig(joint_map={**retarget.LAFAN1_JOINT_MAP, "left_toe": "LeftToeBase"}, ground=False)
    )
    _compare(renamed, rich_clip)


def test_hinge_decomposition_is_exact_for_random_rotations():
    rng = np.random.default_rng(2)
    for names in (("right_hip_x", "right_hip_z", "right_hip_y"), ("left_hip_x", "left_hip_z", "left_hip_y")):
        axes = [humanoid.joint(n).axis for n in names]
        q = rng.uniform(-1.2, 1.2, (40, 3))
        target = retarget._hinge_chain(axes)(q)
        np.testing.assert_allclose(retarget._solve_hinges(target, axes), q, atol=1e-6)
    twist = rot.twist_angle(rot.axis_angle_mat(np.asarray([0.0, -1.0, 0.0]), np.asarray([0.4, -1.3])), [0.0, -1.0, 0.0])
    np.testing.assert_allclose(twist, [0.4, -1.3], atol=1e-9)

"""Humanoid layer, procedural STRIDE reference motions and AMP observations (thesis ch. 4)."""

import dataclasses

import jax
import mujoco
import numpy as np
import pytest

from jaxprior.envs import humanoid
from jaxprior.stride.motion import amp_obs
from jaxprior.stride.motion.clip import make_clip, resample_clip, transform_clip
from jaxprior.stride.motion.gaits import BEHAVIOURS, GAITS, GaitParams
from jaxprior.stride.motion import motions
from jaxprior.envs import rotations as rot

FRAMES_PER_CYCLE = 36  # even, so half a cycle is a whole number of frames


def cycle_clip(behaviour, cycles=2.0):
    """A clip whose gait period is exactly FRAMES_PER_CYCLE frames."""
    period = GAITS[behaviour].period
    return motions.generate(behaviour, cycles * period, FRAMES_PER_CYCLE / period)


@pytest.fixture(scope="module")
def clips():
    return {b: cycle_clip(b) for b in BEHAVIOURS}


def random_states(n, seed=0):
    rng = np.random.default_rng(seed)
    q = np.zeros((n, humanoid.QPOS_SIZE))
    q[:, :3] = rng.normal(size=(n, 3))
    quat = rng.normal(size=(n, 4))
    q[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    q[:, 7:] = rng.uniform(humanoid.JOINT_LOWER, humanoid.JOINT_UPPER, size=(n, humanoid.NUM_JOINTS))
    return q.astype(np.float32), rng.normal(size=(n, humanoid.QVEL_SIZE)).astype(np.float32)


# ---------------------------------------------------------------- humanoid layer


def test_joint_table_is_read_from_the_mjcf():
    m = humanoid.MJ_MODEL
    assert humanoid.NUM_JOINTS == 17 and humanoid.QPOS_SIZE == 24 and humanoid.QVEL_SIZE == 23
    for j in humanoid.HUMANOID_JOINTS:
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j.name)
        assert m.jnt_qposadr[jid] == j.qpos_index == 7 + j.index
        assert m.jnt_dofadr[jid] == j.qvel_index == 6 + j.index
        np.testing.assert_allclose([j.lower, j.upper], m.jnt_range[jid])
    # Brax's action order starts with abdomen_y; ACTUATOR_JOINTS maps it.
    for k in range(m.nu):
        assert humanoid.JOINT_NAMES[humanoid.ACTUATOR_JOINTS[k]] == mujoco.mj_id2name(
            m, mujoco.mjtObj.mjOBJ_JOINT, m.actuator_trnid[k, 0]
        )
    assert humanoid.JOINT_NAMES[humanoid.ACTUATOR_JOINTS[0]] == "abdomen_y"
    np.testing.assert_allclose(humanoid.JOINT_UPPER[humanoid.JOINT_INDEX["right_knee"]], np.radians(-2.0), rtol=1e-6)
    assert humanoid.END_EFFECTOR_BODIES == ("right_lower_arm", "left_lower_arm", "right_foot", "left_foot", "torso")
    assert humanoid.CONTROL_FPS == pytest.approx(1 / 0.015)


def test_tree_kinematics_matches_mujoco():
    q, v = random_states(6)
    kin = humanoid.tree_kinematics(q, v)
    d = mujoco.MjData(humanoid.MJ_MODEL)
    for i in range(len(q)):
        d.qpos[:], d.qvel[:] = q[i], v[i]
        mujoco.mj_forward(humanoid.MJ_MODEL, d)
        ref = humanoid.kinematics_from_data(d)
        for name in ("body_pos", "body_lin_vel", "body_ang_vel", "ee_pos"):
            np.testing.assert_allclose(
                np.asarray(getattr(kin, name))[i], np.asarray(getattr(ref, name)), atol=2e-5, err_msg=name
            )
        got, want = np.asarray(kin.body_quat)[i], np.asarray(ref.body_quat)
        np.testing.assert_allclose(np.abs(np.sum(got * want, -1)), 1.0, atol=1e-5)
    # Kinematics.point maps a body-frame point to the world: the hand geom's centre is an end effector
    hand = np.asarray(humanoid.MJ_MODEL.geom_pos[humanoid.END_EFFECTOR_GEOM_IDS[0]])
    np.testing.assert_allclose(kin.point("right_lower_arm", hand), kin.ee_pos[:, 0], atol=1e-6)


def test_mjx_forward_kinematics_matches_tree():
    q, v = random_states(1, seed=3)
    got = jax.jit(humanoid.forward_kinematics)(q[0], v[0])
    want = humanoid.tree_kinematics(q[0], v[0])
    for name in ("body_pos", "body_lin_vel", "body_ang_vel", "ee_pos"):
        np.testing.assert_allclose(
            np.asarray(getattr(got, name)), np.asarray(getattr(want, name)), atol=2e-5, err_msg=name
        )
    with pytest.raises(ValueError, match="qpos \\(24,\\)"):
        humanoid.forward_kinematics(q, v)


def test_qvel_convention_root_angular_velocity_is_body_frame():
    q, _ = random_states(1, seed=5)
    omega_world = np.asarray([[0.3, -1.2, 0.7]], np.float32)
    qvel = humanoid.velocities_to_qvel(q[:, 3:7], np.zeros((1, 3)), omega_world, np.zeros((1, 17)))
    kin = humanoid.tree_kinematics(q, qvel)
    np.testing.assert_allclose(np.asarray(kin.body_ang_vel)[0, 0], omega_world[0], atol=1e-5)
    lin, ang, jv = humanoid.qvel_to_velocities(q, qvel)
    np.testing.assert_allclose(ang, omega_world, atol=1e-6)
    with pytest.raises(ValueError, match="joint_angles must have last dimension 17"):
        humanoid.pose_to_qpos(np.zeros(3), np.asarray([1.0, 0, 0, 0]), np.zeros(16))


def test_leg_ik_puts_the_foot_on_the_target():
    rng = np.random.default_rng(0)
    for side, leg in motions._LEGS.items():
        direction = np.stack([rng.uniform(-0.4, 0.4, 50), rng.uniform(-0.2, 0.2, 50), -np.ones(50)], -1)
        d = direction / np.linalg.norm(direction, axis=1, keepdims=True) * rng.uniform(0.45, 0.74, (50, 1))
        hx, hy, kn, ok = motions._leg_ik(leg, d)
        assert ok.all()
        q = np.zeros((50, humanoid.QPOS_SIZE), np.float32)
        q[:, 3] = 1.0
        q[:, 7 + humanoid.JOINT_INDEX[leg.names[0]]] = hx
        q[:, 7 + humanoid.JOINT_INDEX[leg.names[2]]] = hy
        q[:, 7 + humanoid.JOINT_INDEX[leg.names[3]]] = kn
        kin = humanoid.tree_kinematics_host(q)
        hip = kin.body_pos[:, humanoid.BODY_INDEX[f"{side}_thigh"]]
        foot = kin.ee_pos[:, humanoid.END_EFFECTORS.index(f"{side}_foot")]
        # the thigh frame with zero hip angles is the hip frame the targets are given in
        zero = q.copy()
        zero[:, 7:] = 0.0
        kin0 = humanoid.tree_kinematics_host(zero)
        hip_rot = np.asarray(rot.quat_to_mat(kin0.body_quat[:, humanoid.BODY_INDEX[f"{side}_thigh"]].astype(np.float64)))
        np.testing.assert_allclose(np.einsum("nba,nb->na", hip_rot, foot - hip), d, atol=2e-5)


# ---------------------------------------------------------------- clips


def test_library_shapes_finite_and_within_joint_ranges():
    lib = motions.library(2.0, 30.0)
    assert list(lib) == list(BEHAVIOURS)
    for name, clip in lib.items():
        assert clip.name == name and clip.fps == 30.0 and clip.num_frames == 61
        shapes = {
            f: np.asarray(getattr(clip, f)).shape
            for f in ("root_pos", "root_quat", "joint_pos", "root_lin_vel", "root_ang_vel", "joint_vel")
        }
        assert shapes == {
            "root_pos": (61, 3),
            "root_quat": (61, 4),
            "joint_pos": (61, 17),
            "root_lin_vel": (61, 3),
            "root_ang_vel": (61, 3),
            "joint_vel": (61, 17),
        }
        for f in shapes:
            assert np.all(np.isfinite(np.asarray(getattr(clip, f)))), (name, f)
        np.testing.assert_allclose(np.linalg.norm(clip.root_quat, axis=-1), 1.0, atol=1e-5)
        assert np.all(clip.joint_pos >= humanoid.JOINT_LOWER - 1e-6) and np.all(clip.joint_pos <= humanoid.JOINT_UPPER + 1e-6), name
        assert clip.qpos().shape == (61, 24) and clip.qvel().shape == (61, 23)
        # forward speed = stride x cadence / 2
        forward = (clip.root_pos[-1, 0] - clip.root_pos[0, 0]) / clip.duration
        assert forward == pytest.approx(GAITS[name].speed, rel=1e-4)


def test_velocities_are_finite_differences(clips):
    clip = clips["Walk"]
    dt = clip.dt
    np.testing.assert_allclose(clip.joint_vel[1:-1], (clip.joint_pos[2:] - clip.joint_pos[:-2]) / (2 * dt), atol=1e-4)
    # the root velocity in qvel moves the torso as its positions do
    kin = humanoid.tree_kinematics_host(np.asarray(clip.qpos()), np.asarray(clip.qvel()))
    np.testing.assert_allclose(kin.body_lin_vel[1:-1, 0], np.asarray(clip.root_lin_vel)[1:-1], atol=1e-4)
    np.testing.assert_allclose(kin.body_ang_vel[1:-1, 0], np.asarray(clip.root_ang_vel)[1:-1], atol=1e-4)


def test_clips_are_periodic(clips):
    for name, clip in clips.items():
        p = GAITS[name]
        a, b = np.asarray(clip.joint_pos[:-FRAMES_PER_CYCLE]), np.asarray(clip.joint_pos[FRAMES_PER_CYCLE:])
        np.testing.assert_allclose(a, b, atol=2e-4, err_msg=name)
        shift = np.asarray(clip.root_pos[FRAMES_PER_CYCLE:]) - np.asarray(clip.root_pos[:-FRAMES_PER_CYCLE])
        np.testing.assert_allclose(
            shift, np.tile([p.stride_length, 0.0, 0.0], (len(shift), 1)), atol=2e-4, err_msg=name
        )
        np.testing.assert_allclose(
            np.abs(np.sum(clip.root_quat[FRAMES_PER_CYCLE:] * clip.root_quat[:-FRAMES_PER_CYCLE], -1)), 1.0, atol=1e-6
        )


def test_clips_are_smooth():
    # For a C² trajectory, halving the frame interval divides second differences by ~4 (by 2 at a kink,
    # by 1 at a jump).
    for name in BEHAVIOURS:
        period = GAITS[name].period
        d2 = [np.abs(np.diff(motions.generate(name, period, k / period).joint_pos, 2, axis=0)).max() for k in (144, 288)]
        assert d2[0] / d2[1] > 3.5, (name, d2)


MIRRORED = ("hip_x", "hip_z", "hip_y", "knee", "shoulder1", "shoulder2", "elbow")


def mirror_sign(joint):
    """+1 if the left hinge's angle equals the right's for mirror-image poses, -1 if it is negated.

    Reflecting y maps a rotation about axis u by θ to a rotation about -M u by θ (M = diag(1, -1, 1)).
    """
    right, left = np.asarray(humanoid.joint(f"right_{joint}").axis), np.asarray(humanoid.joint(f"left_{joint}").axis)
    return -float(np.round(left @ (right * [1.0, -1.0, 1.0])))


def test_left_and_right_are_half_a_cycle_apart(clips):
    half = FRAMES_PER_CYCLE // 2
    for name, clip in clips.items():
        jp = np.asarray(clip.joint_pos)
        right = jp[:, [humanoid.JOINT_INDEX[f"right_{j}"] for j in MIRRORED]]
        left = jp[:, [humanoid.JOINT_INDEX[f"left_{j}"] for j in MIRRORED]] * [mirror_sign(j) for j in MIRRORED]
        gap = np.max(np.abs(right[:-half] - left[half:]))
        if name == "Limp-Walk":  # the right leg is impaired: the legs are not mirror images
            assert gap > 0.1
            continue
        assert gap < 2e-4, name
        # the pelvis twist and the lateral sway change sign half a cycle later
        az = jp[:, humanoid.JOINT_INDEX["abdomen_z"]]
        np.testing.assert_allclose(az[:-half], -az[half:], atol=2e-4)
        y = np.asarray(clip.root_pos)[:, 1]
        np.testing.assert_allclose(y[:-half], -y[half:], atol=2e-4)
        # and the leg is not trivially constant
        assert np.ptp(right[:, MIRRORED.index("knee")]) > 0.5
    assert [mirror_sign(j) for j in MIRRORED] == [1, 1, 1, 1, -1, -1, 1]


def _foot_heights(clip):
    kin = humanoid.tree_kinematics_host(np.asarray(clip.qpos()))
    return {s: kin.ee_pos[:, humanoid.END_EFFECTORS.index(f"{s}_foot")] for s in ("left", "right")}


def test_stance_feet_stay_planted(clips):
    for name, clip in clips.items():
        for side, foot in _foot_heights(clip).items():
            contact = foot[:, 2] < humanoid.FOOT_RADIUS + 1e-4
            assert contact.any() and not contact.all(), (name, side)
            assert foot[:, 2].min() > humanoid.FOOT_RADIUS - 1e-4, (name, side)  # never below the ground
            # every contiguous contact interval: the foot moves less than 5 mm horizontally
            edges = np.flatnonzero(np.diff(np.concatenate([[0], contact.astype(int), [0]])))
            for start, stop in zip(edges[::2], edges[1::2], strict=True):
                xy = foot[start:stop, :2]
                assert np.max(np.ptp(xy, axis=0)) < 5e-3, (name, side, start, stop)


def test_behaviours_differ_in_their_parameters(clips):
    summary = {b: motions.clip_summary(c) for b, c in clips.items()}
    assert summary["Crouch-Walk"]["root_height"] < summary["Walk"]["root_height"] - 0.08
    assert summary["Stoop-Walk"]["root_height"] < summary["Walk"]["root_height"] - 0.05
    assert summary["Run"]["speed"] > 2 * summary["Walk"]["speed"]

    # cadence measured from the clips: touch-downs per second
    def cadence(clip):
        feet = _foot_heights(clip)
        downs = sum(np.sum(np.diff((f[:, 2] < humanoid.FOOT_RADIUS + 1e-4).astype(int)) == 1) for f in feet.values())
        return downs / clip.duration

    assert cadence(clips["Run"]) > 1.3 * cadence(clips["Walk"])

    # flight phase: Run has frames with both feet in the air, Walk never does
    def airborne(clip):
        feet = _foot_heights(clip)
        return np.mean((feet["left"][:, 2] > humanoid.FOOT_RADIUS + 1e-4) & (feet["right"][:, 2] > humanoid.FOOT_RADIUS + 1e-4))

    assert airborne(clips["Run"]) > 0.1 and airborne(clips["Walk"]) == 0.0
    # stomping lifts the feet higher; stooping pitches the torso forward
    lift = {b: max(f[:, 2].max() for f in _foot_heights(clips[b]).values()) for b in ("Stomp-Walk", "Walk")}
    assert lift["Stomp-Walk"] > lift["Walk"] + 0.1
    pitch = {
        b: np.mean(np.asarray(rot.quat_to_mat(np.asarray(clips[b].root_quat, np.float64)))[:, 0, 2])
        for b in ("Stoop-Walk", "Walk")
    }
    assert pitch["Stoop-Walk"] > pitch["Walk"] + 0.4  # sin(torso pitch)
    # joyful arms swing more than walking arms
    arms = [humanoid.JOINT_INDEX[n] for n in ("right_shoulder1", "right_shoulder2")]
    assert (
        np.ptp(clips["Joyful-Walk"].joint_pos[:, arms], axis=0).sum()
        > 2 * np.ptp(clips["Walk"].joint_pos[:, arms], axis=0).sum()
    )
    # every pair of behaviours is measurably different
    for i, a in enumerate(BEHAVIOURS):
        for b in BEHAVIOURS[i + 1 :]:
            assert (
                np.mean(np.abs(clips[a].joint_pos[:FRAMES_PER_CYCLE] - clips[b].joint_pos[:FRAMES_PER_CYCLE])) > 0.03
            ), (a, b)


def test_seed_and_variation():
    base = motions.generate("walk", 1.0, 30.0)
    a = motions.generate("Walk", 1.0, 30.0, seed=7, variation=0.1)
    b = motions.generate("Walk", 1.0, 30.0, seed=7, variation=0.1)
    c = motions.generate("Walk", 1.0, 30.0, seed=8, variation=0.1)
    np.testing.assert_array_equal(a.joint_pos, b.joint_pos)
    assert np.abs(a.joint_pos - c.joint_pos).max() > 0.05 and np.abs(a.joint_pos - base.joint_pos).max() > 0.05
    assert np.all(a.joint_pos >= humanoid.JOINT_LOWER - 1e-6) and np.all(a.joint_pos <= humanoid.JOINT_UPPER + 1e-6)
    with pytest.raises(ValueError, match="unknown behaviour 'moonwalk'"):
        motions.generate("moonwalk", 1.0, 30.0)
    with pytest.raises(ValueError, match="too long"):
        motions.generate_from_params(dataclasses.replace(GAITS["Walk"], stride_length=2.8, cadence=0.8), 1.0, 30.0)
    with pytest.raises(Exception, match="duty_factor"):
        GaitParams(duty_factor=0.95)


def test_resample_and_transform():
    clip = motions.generate("Jaunty-Walk", 1.0, 30.0)
    fine = resample_clip(clip, 60.0)
    assert fine.num_frames == 61 and fine.duration == pytest.approx(clip.duration)
    np.testing.assert_allclose(fine.joint_pos[::2], clip.joint_pos, atol=1e-5)
    np.testing.assert_allclose(np.abs(np.sum(fine.root_quat[::2] * clip.root_quat, -1)), 1.0, atol=1e-6)
    turned = transform_clip(clip, yaw=np.pi / 2, offset=(1.0, 2.0))
    np.testing.assert_allclose(turned.root_pos[:, 0], 1.0 - clip.root_pos[:, 1], atol=1e-5)
    np.testing.assert_allclose(turned.root_pos[:, 1], 2.0 + clip.root_pos[:, 0], atol=1e-5)
    np.testing.assert_allclose(turned.joint_pos, clip.joint_pos)


def test_plots_write_pngs(tmp_path):
    paths = motions.plot_behaviours(tmp_path, fps=15.0)
    assert set(paths) == set(BEHAVIOURS)
    for p in paths.values():
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


# ---------------------------------------------------------------- AMP observations


def test_amp_features_equal_for_reference_and_simulated_pose(clips):
    clip = clips["Run"]
    feats = amp_obs.clip_features(clip)
    assert feats.shape == (clip.num_frames, amp_obs.AMP_FEATURE_SIZE) and amp_obs.AMP_FEATURE_SIZE == 62
    qp, qv = np.asarray(clip.qpos()), np.asarray(clip.qvel())
    d = mujoco.MjData(humanoid.MJ_MODEL)
    for i in range(0, clip.num_frames, 7):
        d.qpos[:], d.qvel[:] = qp[i], qv[i]
        mujoco.mj_forward(humanoid.MJ_MODEL, d)
        np.testing.assert_allclose(amp_obs.amp_features_from_data(d), feats[i], atol=2e-5)
    jitted = jax.jit(amp_obs.amp_features)(qp, qv)
    np.testing.assert_allclose(np.asarray(jitted), feats, atol=2e-5)
    s = amp_obs.AMP_FEATURE_SLICES
    np.testing.assert_allclose(feats[:, s["root_height"]][:, 0], clip.root_pos[:, 2], atol=1e-6)
    np.testing.assert_allclose(feats[:, s["joint_pos"]], clip.joint_pos, atol=1e-6)


def test_amp_features_ignore_heading_and_position(clips):
    clip = clips["Limp-Walk"]
    base = amp_obs.clip_features(clip)
    for yaw in (0.7, -2.5, np.pi):
        moved = amp_obs.clip_features(transform_clip(clip, yaw=yaw, offset=(3.0, -4.0)))
        np.testing.assert_allclose(moved, base, atol=2e-5)
    # but a change of pitch (not a heading change) is seen
    pitch = rot.quat_from_axis_angle(np.asarray([0.0, 1.0, 0.0]), 0.3)
    tilted = make_clip(
        clip.root_pos, rot.quat_mul(np.asarray(clip.root_quat, np.float64), pitch), clip.joint_pos, clip.fps
    )
    assert (
        np.abs(
            amp_obs.clip_features(tilted)[:, amp_obs.AMP_FEATURE_SLICES["root_rotation"]]
            - base[:, amp_obs.AMP_FEATURE_SLICES["root_rotation"]]
        ).max()
        > 0.2
    )


def test_amp_observation_and_reference_sampler(clips):
    frames = np.arange(5 * 3, dtype=np.float32).reshape(5, 3)
    obs = amp_obs.amp_observation(frames, n=3)
    assert obs.shape == (3, 9)
    np.testing.assert_array_equal(obs[1], np.concatenate([frames[1], frames[2], frames[3]]))
    with pytest.raises(ValueError, match="n must be >= 2"):
        amp_obs.amp_observation(frames, n=1)

    short = motions.generate("Walk", 0.2, 30.0)
    sampler = amp_obs.reference_sampler({"Run": clips["Run"], "Walk": short}, n=2, fps=humanoid.CONTROL_FPS)
    run = amp_obs.amp_observation(amp_obs.clip_features(resample_clip(clips["Run"], humanoid.CONTROL_FPS)), 2)
    walk = amp_obs.amp_observation(amp_obs.clip_features(resample_clip(short, humanoid.CONTROL_FPS)), 2)
    assert sampler.windows.shape == (len(run) + len(walk), 2 * amp_obs.AMP_FEATURE_SIZE)
    draw = jax.jit(lambda s, k: s.sample(k, 512))
    batch = np.asarray(draw(sampler, jax.random.key(0)))
    assert batch.shape == (512, 124)
    every = np.concatenate([run, walk])
    dist = np.min(np.abs(batch[:, None, :] - every[None, :, :]).max(-1), axis=1)
    assert dist.max() < 1e-5  # every draw is a real reference window
    from_walk = np.mean(np.min(np.abs(batch[:, None, :] - walk[None]).max(-1), axis=1) < 1e-5)
    assert 0.4 < from_walk < 0.6  # clips are drawn uniformly despite their different lengths

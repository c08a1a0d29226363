"""The MJX excavator (thesis ch. 2): kinematics, hydraulics, infraction counters, engine model, wrappers.

Every scripted episode runs in ONE compiled batch (``vec_step`` over a world per scenario), so the
expensive MJX compilation happens once for the whole file; each test then reads its world's record.
"""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxprior.core.config import ConfigError
from jaxprior.core.env import vec_reset, vec_step
from jaxprior.envs.excavator import engine as eng
from jaxprior.envs.excavator import kinematics as kin
from jaxprior.envs.excavator import spec
from jaxprior.envs.excavator.env import (
    EPISODE_LENGTH,
    BraxExcavatorEnv,
    ExcavatorConfig,
    ExcavatorEnv,
    info_keys,
    track_pressures,
)
from jaxprior.envs.excavator import events as scoring

XLA_OPTIMISED = True  # MJX physics runs ~14x slower at XLA's level 0 (tests/conftest.py)

T = 280  # steps per scripted episode (the thesis' limit)
W = 4  # waypoints per scenario (padded)
#: (first step, last step + 1, steps commanded, set-point) of each joint's phase in the "iso" run
ISO_PHASES = ((0, 80, 40, 0.4), (80, 150, 60, 0.8), (150, 220, 60, 0.8), (220, 280, 60, 0.8))
TABLE_2_2 = ("balls_knocked", "barrels_knocked", "barrels_touched", "equipment_collisions", "poles_fell", "poles_touched")


@pytest.fixture(scope="module")
def env():
    return ExcavatorEnv()


def _polar(r, phi_deg, z):
    a = math.radians(phi_deg)
    return np.array([r * math.cos(a), r * math.sin(a), z], np.float32)


def _ik(p, elevation_deg=-75.0):
    return np.asarray(kin.inverse_kinematics(p, math.radians(elevation_deg)))


def _pad(wps):
    wps = [np.asarray(w, np.float32) for w in wps]
    return np.stack(wps + [wps[-1]] * (W - len(wps)))


def _scenarios(env):
    """name -> (waypoints or None, open-loop actions (T, 4))."""
    q0, qg = env.start_q, env.goal_q
    none = np.zeros((T, 4), np.float32)
    sc = {
        "safe": (_pad(kin.safe_waypoints(q0, qg)), none),
        "direct": (_pad([qg]), none),  # careless: all joints straight to the goal pose
        "chord": (_pad([_ik(env.start + (env.goal - env.start) * f) for f in (0.33, 0.66, 1.0)]), none),
        "pole": (_pad([_ik(_polar(7.0, 30, 1.2)), _ik(_polar(7.0, 0, 1.2))]), none),  # through pole 0 and its ball
        # over the poles, down between pole 1 and barrel 0, then swing into barrel 0 at 0.6 m
        "barrel": (_pad([_ik(_polar(7.0, -22, 2.8)), _ik(_polar(7.0, -22, 0.6)), _ik(_polar(7.0, -50, 0.6))]), none),
        "ground": (_pad([_ik(_polar(7.0, spec.ARC_HALF_ANGLE_DEG, -0.3))]), none),
        # bucket curled in over the left track, then lowered onto it
        "self": (_pad([np.radians([30, 30, -150, -70]), np.radians([30, 0, -156, -70])]), none),
        "zero": (None, none),
    }
    # one joint after the other (phases ISO_PHASES), then at rest until the next (ball 1 is dropped here too)
    a = np.zeros((T, 4), np.float32)
    for j, (start, _, on, level) in enumerate(ISO_PHASES):
        a[start : start + on, j] = level
    sc["iso"] = (None, a)
    a = np.zeros((T, 4), np.float32)
    a[:, 1:] = 1.0
    sc["sat_high"] = (None, a)  # boom up, stick out, bucket open, held against the limits
    a = np.zeros((T, 4), np.float32)
    a[:, 1], a[:, 2], a[:, 3] = 1.0, -1.0, -1.0
    a[:200, 0] = 1.0
    # boom up (clear of the ground), stick in, bucket curled, against the limits; full swing to the left
    sc["sat_low"] = (None, a)
    return sc


@pytest.fixture(scope="module")
def runs(env):
    sc = _scenarios(env)
    names = list(sc)
    n = len(names)
    has_wp = np.asarray([sc[k][0] is not None for k in names])
    wp = np.stack([sc[k][0] if sc[k][0] is not None else np.zeros((W, 4), np.float32) for k in names])
    open_loop = np.stack([sc[k][1] for k in names], 1)  # (T, B, 4)
    vs = vec_reset(env, jax.random.PRNGKey(0), n)
    drop = names.index("iso")
    ball_z = env._obj_qadr[env.n_poles + env.n_barrels + 1] + 2  # ball 1 (on pole 1)
    qpos = vs.env.inner.data.qpos.at[drop, ball_z].add(1.0)
    vs = vs.replace(env=vs.env.replace(inner=vs.env.inner.replace(data=vs.env.inner.data.replace(qpos=qpos))))

    def body(carry, a_open):
        vs, idx = carry
        q = vs.env.inner.data.qpos[:, env._qadr]
        a_wp, idx = jax.vmap(lambda q, w, i: kin.waypoint_setpoints(q, w, i))(q, jnp.asarray(wp), idx)
        a = jnp.where(jnp.asarray(has_wp)[:, None], a_wp, a_open)
        vs, out = vec_step(env, vs, a, episode_length=T + 1)
        qpos = vs.env.inner.data.qpos
        return (vs, idx), (out, q, a, vs.env.inner.touching, qpos)

    roll = jax.jit(lambda vs: jax.lax.scan(body, (vs, jnp.zeros((n,), jnp.int32)), jnp.asarray(open_loop)))
    _, (out, q_before, actions, touching, qpos) = jax.device_get(roll(vs))
    first_obs = np.asarray(vs.env.obs)
    res = {}
    for b, name in enumerate(names):
        done = np.asarray(out.done[:, b]) > 0
        end = int(np.argmax(done)) + 1 if done.any() else T  # up to and including the first terminal step
        res[name] = {
            "info": {k: np.asarray(v[:end, b]) for k, v in out.info.items()},
            "obs": np.asarray(out.final_obs[:end, b]),
            "reward": np.asarray(out.reward[:end, b]),
            "terminated": np.asarray(out.terminated[:end, b]),
            "q_before": np.asarray(q_before[:end, b]),
            "touching": np.asarray(touching[:end, b]),
            "qpos": np.asarray(qpos[:end, b]),
            "first_obs": first_obs[b],
            "end": end,
        }
    return res


def _totals(r):
    return {c: float(r["info"][f"total_{c}"][-1]) for c in scoring.COUNTERS}


# ------------------------------------------------------------------ model and kinematics


def test_forward_kinematics_matches_mujoco_sites(env):
    m = env.mj_model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    lo, hi = env._lo[1:], env._hi[1:]
    for _ in range(6):
        q = np.concatenate([[rng.uniform(-np.pi, np.pi)], rng.uniform(lo, hi)])
        d.qpos[env._qadr] = q
        mujoco.mj_kinematics(m, d)
        sites = np.stack([d.site(s).xpos for s in ("boom_tip", "stick_tip", "bucket_tip")])
        np.testing.assert_allclose(np.asarray(kin.forward_kinematics(q)), sites, atol=1e-4)


def test_inverse_kinematics_round_trip():
    for p, e in ((_polar(7.0, 44.33, 2.4), -75.0), (_polar(5.5, -30.0, 0.5), -80.0), (_polar(8.0, 100.0, 3.0), -20.0)):
        q = kin.inverse_kinematics(p, math.radians(e))
        np.testing.assert_allclose(np.asarray(kin.bucket_tip(q)), p, atol=1e-4)
        assert float(kin.bucket_elevation(q)) == pytest.approx(math.radians(e), abs=1e-5)
        assert bool(kin.within_limits(q))


def test_model_uses_only_primitives_mjx_collides_and_filters_pairs(env):
    m = env.mj_model
    types = {int(t) for t in m.geom_type[(m.geom_contype | m.geom_conaffinity) > 0]}
    assert types <= {int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_SPHERE)}
    from mujoco.mjx._src.collision_driver import geom_pairs

    names = lambda g: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)  # noqa: E731
    pairs = {tuple(sorted((names(a), names(b)))) for a, b, _ in geom_pairs(m)}
    assert ("bucket_lip", "ground") in pairs and ("ground", "stick") in pairs
    assert ("bucket_shell", "track_left") in pairs and ("pole0", "stick") in pairs
    assert ("ball0", "pole0_cradle0") in pairs and ("ball0", "pole1_cradle0") not in pairs  # excluded
    assert not any(a.startswith("barrel") and b.startswith("pole") for a, b in pairs)  # object-object off
    assert not any("track" in a and "track" in b for a, b in pairs)
    # the machine's mass is the thesis' 21 t
    total = float(m.body_subtreemass[0]) - sum(
        float(m.body_mass[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)]) for n in env.object_names
    )
    assert total + spec.BASE_MASS == pytest.approx(spec.MACHINE_MASS, rel=1e-6)


def test_reset_observation_and_info(env):
    s = env.reset(jax.random.PRNGKey(1))
    obs = np.asarray(s.obs)
    assert obs.shape == (19,) and env.observation_size == 19 and np.isfinite(obs).all()
    np.testing.assert_allclose(obs[:4], env.start_q, atol=1e-6)
    np.testing.assert_allclose(obs[4:17], 0.0, atol=1e-6)
    assert obs[17] == pytest.approx(1.0, abs=1e-5)  # normalised distance at the start
    assert obs[18] == pytest.approx(math.radians(-2 * spec.ARC_HALF_ANGLE_DEG), abs=1e-4)  # swing still to go (to the right)
    assert tuple(sorted(s.info)) == tuple(sorted(info_keys()))
    for c in scoring.COUNTERS:
        assert float(s.info[c]) == 0.0 and float(s.info[f"total_{c}"]) == 0.0
    assert float(s.info["start_goal_distance"]) == pytest.approx(math.dist(spec.THESIS_START, spec.THESIS_GOAL), abs=1e-3)
    assert env.episode_length == EPISODE_LENGTH == 280
    with pytest.raises(ValueError, match="shape"):
        env.step(s, jnp.zeros((3,)))
    with pytest.raises(ConfigError):
        ExcavatorConfig(goal_tolerance=-1.0)


# ------------------------------------------------------------------ actuation and physics


def test_a_command_moves_its_own_joint_only(runs):
    q = runs["iso"]["q_before"]
    for j, (name, (start, stop, _, _)) in enumerate(zip(spec.JOINTS, ISO_PHASES)):
        phase = q[start:stop]
        dq = phase - phase[0]
        assert dq[-1, j] > 0.2, (name, dq[-1])
        others = np.delete(np.abs(dq), j, axis=1)
        assert others.max() < 0.025, (name, others.max(axis=0))  # inertial coupling only (< 1.5°)


def test_joint_limits_hold_under_saturating_commands(runs):
    lo = np.asarray([spec.JOINT_RANGE[j][0] for j in spec.JOINTS[1:]])
    hi = np.asarray([spec.JOINT_RANGE[j][1] for j in spec.JOINTS[1:]])
    q_high = runs["sat_high"]["q_before"][:, 1:]
    q_low = runs["sat_low"]["q_before"][:, 1:]
    for q in (q_high, q_low):
        assert (q >= lo - 0.02).all() and (q <= hi + 0.02).all()
    np.testing.assert_allclose(q_high[-1], hi, atol=0.05)  # pressed against the upper limits
    np.testing.assert_allclose(q_low[-1, 1:], lo[1:], atol=0.05)  # stick in, bucket curled
    assert q_low[-1, 0] == pytest.approx(hi[0], abs=0.05)  # boom up


def test_gravity_ball_falls_and_arm_does_not_sag(runs, env):
    z = runs["iso"]["qpos"][:, env._obj_qadr[env.n_poles + env.n_barrels + 1] + 2]
    z0 = spec.ball_rest_height() + 1.0
    t = 12 / 60.0  # after 12 control steps, still in free fall
    assert z[11] == pytest.approx(z0 - 0.5 * 9.81 * t * t, abs=0.02)
    assert z.min() < spec.ball_rest_height() - 0.1 or z[-1] < z0 - 0.9  # it came down
    q = runs["zero"]["q_before"]
    assert np.abs(q - q[0]).max() < 2e-3  # hydraulic lock: no sag under zero command
    assert sum(_totals(runs["zero"]).values()) == 0.0


def test_swing_rate_is_limited_to_11_rpm(runs):
    w = runs["sat_low"]["obs"][:, 4]
    vmax = 11.25 * 2 * math.pi / 60
    assert w.max() <= vmax * 1.02
    assert w.max() >= vmax * 0.95  # a full set-point reaches the rated swing speed


# ------------------------------------------------------------------ counters and score


def test_counters_are_events_that_add_up(runs):
    for name, r in runs.items():
        for c in (*scoring.COUNTERS, "bucket_self_contact"):
            inc, tot = r["info"][c], r["info"][f"total_{c}"]
            assert (inc >= 0).all() and np.array_equal(inc, np.round(inc)), (name, c)
            np.testing.assert_allclose(np.cumsum(inc), tot, err_msg=f"{name}/{c}")
        tot = _totals(r)  # an equipment collision is a contact with any object, touches included
        assert tot["equipment_collisions"] >= tot["poles_touched"] + tot["barrels_touched"], name
    # a long push into a barrel is a few touch events, not one per frame of contact
    r = runs["barrel"]
    assert r["touching"][:, 4].sum() > 3 * r["info"]["total_barrels_touched"][-1] > 0


def test_each_counter_fires_in_its_scripted_collision(runs):
    pole = _totals(runs["pole"])
    assert pole["poles_touched"] >= 1 and pole["poles_fell"] >= 1 and pole["balls_knocked"] >= 1
    assert pole["equipment_collisions"] >= 1
    barrel = _totals(runs["barrel"])
    assert barrel["barrels_touched"] >= 1 and barrel["barrels_knocked"] >= 1 and barrel["equipment_collisions"] >= 1
    assert barrel["poles_touched"] == 0
    assert _totals(runs["ground"])["environment_collisions"] >= 1
    assert runs["self"]["info"]["total_bucket_self_contact"][-1] >= 1
    for careless in ("direct", "chord"):  # the course is laid out so that careless paths hit something
        assert sum(_totals(runs[careless])[c] for c in TABLE_2_2) >= 2, careless


def test_clear_scripted_path_reaches_the_goal_without_infractions(runs, env):
    r = runs["safe"]
    assert all(v == 0.0 for v in _totals(r).values())
    assert r["info"]["total_bucket_self_contact"][-1] == 0.0
    assert r["terminated"][-1] == 1.0 and r["end"] < T  # reached the goal within the time limit
    assert r["info"]["bucket_goal_distance"][-1] < env.config.goal_tolerance


def test_score_is_table_2_2_penalties_of_the_counts(runs):
    seen_negative = False
    for name, r in runs.items():
        expected = scoring.score(_totals(r))
        assert float(r["info"]["score"][-1]) == pytest.approx(expected), name
        seen_negative |= expected < 0
    assert seen_negative
    assert _totals(runs["ground"])["environment_collisions"] >= 1 and runs["ground"]["info"]["score"][-1] == 0.0


# ------------------------------------------------------------------ engine model


def test_engine_idles_at_rest_and_works_harder_when_moving(runs):
    p = eng.EngineParams()
    rest, work = runs["zero"]["info"], runs["safe"]["info"]
    np.testing.assert_allclose(rest["engine_power_kw"], p.aux_power_kw, rtol=1e-3)  # idle power only
    np.testing.assert_allclose(rest["engine_rpm"], p.idle_rpm, rtol=1e-3)
    assert rest["idle_time_s"][-1] == pytest.approx(len(rest["idle"]) / 60.0, rel=1e-3)
    assert rest["idle_count"][-1] == 1.0  # left idling once (after 1 s)
    assert work["engine_power_kw"].mean() > 3 * p.aux_power_kw
    assert work["engine_power_kw"].max() <= p.rated_power_kw + 1e-3
    n = len(work["idle"])
    assert work["fuel_used_l"][-1] > rest["fuel_used_l"][n - 1] * 3
    assert work["engine_rpm"].max() > p.idle_rpm + 300


def test_engine_averages_are_running_means(runs):
    info = runs["safe"]["info"]
    n = np.arange(1, len(info["idle"]) + 1)
    for avg, inst in (
        ("engine_avg_power_pct", "engine_power_pct"),
        ("engine_torque_avg_pct", "engine_torque_pct"),
        ("fuel_rate_avg_lph", "fuel_rate_lph"),
        ("fuel_rate_avg_pct", "fuel_rate_pct"),
        ("engine_rpm_avg_pct", "engine_rpm_pct"),
    ):
        np.testing.assert_allclose(info[avg], np.cumsum(info[inst]) / n, rtol=1e-4, err_msg=avg)
    np.testing.assert_allclose(info["fuel_used_l"], np.cumsum(info["fuel_rate_lph"]) / 60.0 / 3600.0, rtol=1e-4)
    np.testing.assert_allclose(info["engine_torque_nm"], info["engine_power_kw"] * 1e3 / (info["engine_rpm"] * 2 * np.pi / 60), rtol=1e-4)


def test_engine_model_curves():
    p = eng.EngineParams()
    s = eng.engine_init(p)
    s1, out = eng.engine_step(p, s, 0.0, 1 / 60)
    assert float(out["engine_power_kw"]) == pytest.approx(p.aux_power_kw, rel=1e-4)
    step = jax.jit(lambda s: eng.engine_step(p, s, 500e3, 1 / 60))
    for _ in range(240):  # 4 s flat out
        s, out = step(s)
    assert float(out["engine_power_kw"]) == pytest.approx(p.rated_power_kw, rel=1e-4)
    assert float(out["engine_rpm"]) == pytest.approx(p.rated_rpm, rel=1e-3)
    assert float(out["fuel_rate_pct"]) == pytest.approx(100.0, rel=1e-3)
    assert float(out["fuel_rate_lph"]) == pytest.approx(p.max_fuel_rate_lph, rel=1e-3)
    loads = np.linspace(0.05, 1.0, 20)
    bsfc = np.asarray(p.bsfc(loads))
    assert 195 < bsfc.min() < 215 and loads[bsfc.argmin()] >= 0.6  # best efficiency at high load
    assert bsfc[0] > 1.5 * bsfc.min()  # poor efficiency at light load
    with pytest.raises(ValueError, match="hydraulic_efficiency"):
        eng.EngineParams(hydraulic_efficiency=1.5)


def test_engine_calibration_overrun_share_governor_and_the_uncalibrated_engine():
    """The Table 2.6 calibration (engine module docstring): overrunning joint power costs c_o of driving power, the
    engine stays at low idle under light demand (torque % / power % near 2, as every row of Table 2.6), a light
    load burns the thesis' expert fuel rate; EngineParams.uncalibrated() is the earlier engine."""
    cal, old = eng.EngineParams(), eng.EngineParams.uncalibrated()
    dt = 1 / 60

    run = jax.jit(lambda p, drive_w, over_w: jax.lax.scan(lambda s, _: eng.engine_step(p, s, drive_w, dt, over_w),
                                                         eng.engine_init(p), None, length=240)[1], static_argnums=0)

    def steady(p, drive_w, over_w=0.0):  # 4 s at a constant load: the outputs of the last step
        return {k: float(v[-1]) for k, v in run(p, drive_w, over_w).items()}

    def pump_kw(p, out):  # delivered power minus the auxiliary load at that speed
        return out["engine_power_kw"] - p.aux_power_kw * out["engine_rpm"] / p.idle_rpm

    # overrunning power: c_o of driving power in the calibrated engine, all of it in the uncalibrated one
    drive, over = steady(cal, 7.2e3), steady(cal, 0.0, 7.2e3)
    assert pump_kw(cal, drive) == pytest.approx(7.2 / cal.hydraulic_efficiency, rel=1e-3)
    assert pump_kw(cal, over) == pytest.approx(cal.overrun_share * 7.2 / cal.hydraulic_efficiency, rel=1e-3)
    assert 0 < cal.overrun_share < 1 and old.overrun_share == 1.0
    assert steady(old, 12e3)["engine_power_kw"] == pytest.approx(steady(old, 0.0, 12e3)["engine_power_kw"], rel=1e-5)
    # governor: low idle up to l_0 of rated demand, rated speed at full demand; the old one sped up at any load
    light = cal.governor_idle_load * cal.rated_power_kw
    assert float(cal.governor_target(0.99 * light)) == pytest.approx(cal.idle_rpm)
    assert float(cal.governor_target(1.2 * light)) > cal.idle_rpm + 10
    assert float(cal.governor_target(cal.rated_power_kw)) == pytest.approx(cal.rated_rpm)
    assert float(old.governor_target(0.05 * old.rated_power_kw)) > old.idle_rpm + 100
    assert drive["engine_rpm"] == pytest.approx(cal.idle_rpm, rel=1e-4)
    # at low idle torque % / power % = n_rated / (1.15 n_idle): 1.96, Table 2.6's rows are 1.91-2.02
    ratio = drive["engine_torque_pct"] / drive["engine_power_pct"]
    assert 1.9 < ratio < 2.05, ratio
    assert 1.0 < steady(old, 12e3)["engine_torque_pct"] / steady(old, 12e3)["engine_power_pct"] < 1.6
    # fuel: a light load (here 16 kW, 13 % of rated) burns 3-5 L/h (the thesis' experts), near a diesel's best
    # BSFC; idling burns less than the uncalibrated engine did (speed-dependent friction, lower idle)
    assert 10.0 < drive["engine_power_pct"] < 20.0
    assert 3.0 < drive["fuel_rate_lph"] < 5.0, drive["fuel_rate_lph"]
    bsfc = drive["fuel_rate_lph"] * cal.diesel_density_kg_per_l / drive["engine_power_kw"] * 1e3
    assert 180 < bsfc < 300, bsfc
    assert steady(cal, 0.0)["fuel_rate_lph"] < 0.7 * steady(old, 0.0)["fuel_rate_lph"]
    with pytest.raises(ValueError, match="overrun_share"):
        eng.EngineParams(overrun_share=1.5)
    with pytest.raises(ValueError, match="governor_idle_load"):
        eng.EngineParams(governor_idle_load=1.0)


def test_track_pressures_balance_the_weight():
    area = 2 * spec.TRACK_SHOE_WIDTH * spec.TRACK_CONTACT_LENGTH
    centred = np.asarray(track_pressures(jnp.zeros(2)))
    np.testing.assert_allclose(centred, spec.MACHINE_MASS * 9.81 / area / 1e3, rtol=1e-5)
    fwd_left = np.asarray(track_pressures(jnp.asarray([0.4, 0.3])))
    assert fwd_left[0] > fwd_left[1] > fwd_left[3] and fwd_left[0] > fwd_left[2] > fwd_left[3]
    # force balance: mean of end pressures over each (trapezoidal) track times area = weight
    mean_left = 0.5 * (fwd_left[0] + fwd_left[2])
    mean_right = 0.5 * (fwd_left[1] + fwd_left[3])
    total = (mean_left + mean_right) * 1e3 * spec.TRACK_SHOE_WIDTH * spec.TRACK_CONTACT_LENGTH
    assert total == pytest.approx(spec.MACHINE_MASS * 9.81, rel=1e-5)


# ------------------------------------------------------------------ reward, observation, wrappers


def test_task_reward_is_normalised_distance(runs, env):
    for name, r in runs.items():
        d = r["info"]["bucket_goal_distance"]
        expected = np.maximum(1.0 - d / env.start_goal_distance, -1.0)
        np.testing.assert_allclose(r["reward"], expected, atol=1e-5, err_msg=name)
        assert (r["reward"] <= 1.0).all() and (r["reward"] >= -1.0).all()
        np.testing.assert_allclose(r["obs"][:, 17], d / env.start_goal_distance, atol=1e-5)
        assert np.isfinite(r["obs"]).all() and r["obs"].shape[1] == 19
    assert runs["safe"]["reward"][-1] > 0.95


def test_thesis_task_reward_is_eq_2_7_divided_by_the_start_goal_distance(env):
    thesis = ExcavatorEnv(ExcavatorConfig(task_reward="thesis"))
    d0 = thesis.start_goal_distance
    d = np.array([0.0, 0.3, 0.99, 1.01, 5.0, d0, d0 + 1.0, 30.0], np.float32)
    np.testing.assert_allclose(np.asarray(thesis._reward(jnp.asarray(d))), np.maximum((1.0 - d) / d0, -1.0), atol=1e-6)
    # Eq. 2.7's sign: every step farther than 1 m from the goal costs reward, so ending the episode there pays;
    # the normalised form pays for every step closer than the start.
    assert (np.asarray(thesis._reward(jnp.asarray(d[d > 1.0]))) < 0).all()
    assert float(env._reward(jnp.asarray(5.0))) > 0 > float(thesis._reward(jnp.asarray(5.0)))


def test_tip_velocity_observation_matches_finite_differences(runs):
    obs = runs["safe"]["obs"]
    tips = np.asarray(kin.forward_kinematics(obs[:, :4]))  # (T, 3, 3)
    fd = (tips[2:] - tips[:-2]) * 60.0 / 2.0
    v = obs[1:-1, 8:17].reshape(-1, 3, 3)
    assert np.abs(fd - v).max() < 0.15 * max(1.0, np.abs(v).max())


def test_brax_wrapper_vmaps_64_worlds_under_jit(env):
    from brax.envs.wrappers import training

    benv = BraxExcavatorEnv(env=env)
    assert benv.observation_size == 19 and benv.action_size == 4 and benv.backend == "mjx"
    wrapped = training.wrap(benv, episode_length=EPISODE_LENGTH)
    keys = jax.random.split(jax.random.PRNGKey(0), 64)
    state = wrapped.reset(keys)  # eagerly, as a host loop would
    step = jax.jit(wrapped.step)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (64, 4), minval=-1, maxval=1)
    for _ in range(3):
        state = step(state, actions)
    assert step._cache_size() == 1  # the eager reset state and the step's output hit the same compilation
    assert state.obs.shape == (64, 19) and bool(jnp.isfinite(state.obs).all())
    assert state.metrics["score"].shape == (64,)
    assert int(state.info["steps"][0]) == 3
    q = state.pipeline_state.data.qpos[:, benv.env._qadr]
    assert float(jnp.abs(q - jnp.asarray(benv.env.start_q)).max()) > 1e-4  # the worlds moved


def test_explicit_servo_damping_is_stable_over_arm_poses():
    """dt * max eig(M^-1 diag(kv)) < 1 over random poses (explicit Euler damping diverges above 2).

    Uses the CPU MuJoCo model (no MJX compile); the joint-space mass matrix includes the armature."""
    import mujoco

    from jaxprior.envs.excavator import spec
    from jaxprior.envs.excavator.env import ExcavatorEnv

    env = ExcavatorEnv()
    m = env.mj_model
    d = mujoco.MjData(m)
    qadr, dadr = np.asarray(env._qadr), np.asarray(env._dadr)
    names = ("swing", "boom", "stick", "bucket")
    kv = np.diag([spec.SERVO_KV[j] for j in names])
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(200):
        d.qpos[:] = m.qpos0
        d.qpos[qadr] = [rng.uniform(-np.pi, np.pi)] + [rng.uniform(*spec.JOINT_RANGE[j]) for j in names[1:]]
        mujoco.mj_forward(m, d)
        cols = []
        for c in dadr:
            e, r = np.zeros(m.nv), np.zeros(m.nv)
            e[c] = 1.0
            mujoco.mj_mulM(m, d, r, e)
            cols.append(r[dadr])
        mj = np.stack(cols, 1)
        worst = max(worst, float(np.max(np.real(np.linalg.eigvals(np.linalg.solve(mj, kv))))) * m.opt.timestep)
    assert 0.05 < worst < 1.0, worst


def test_diverged_physics_ends_the_episode_cleanly(env):
    """A non-finite simulator state ends the episode: zero obs/reward, last finite info, physics_failure=1."""
    step = jax.jit(env.step)  # the same programs as the Gymnasium adapter's (tests/test_gymnasium_adapter.py)
    s0 = jax.jit(env.reset)(jax.random.PRNGKey(0))
    s1 = step(s0, jnp.asarray([0.2, 0.5, -0.3, 0.1]))
    assert float(s1.info["physics_failure"]) == 0.0 and float(s1.terminated) == 0.0
    data = s1.inner.data
    bad = s1.replace(inner=s1.inner.replace(data=data.replace(qvel=data.qvel.at[0].set(jnp.nan))))
    s2 = step(bad, jnp.zeros((4,)))
    assert float(s2.info["physics_failure"]) == 1.0 and float(s2.terminated) == 1.0
    assert float(s2.reward) == 0.0 and not np.any(np.asarray(s2.obs))
    for k in ("bucket_goal_distance", "score", "engine_avg_power_pct"):
        assert np.isfinite(float(s2.info[k])) and float(s2.info[k]) == float(s1.info[k]), k


def test_brax_ppo_train_runs_on_the_excavator(env, monkeypatch):
    """Brax's own trainer (`brax.training.agents.ppo.train`) accepts the stock env end to end - its training
    wrappers, its evaluator (which scans `EvalWrapper(wrap(env)).step`, so the metrics the env adds at reset
    must survive a step) and its progress callback - for a few thousand steps.

    Brax 0.14.2 calls `jax.device_put_replicated`, which jax 0.10 removed (an incompatibility between those
    two packages, not of our env); for this test only it is restored as benchmarks/ppo_vs_brax.py does."""
    from brax.training.agents.ppo import train as brax_ppo

    if not hasattr(jax, "device_put_replicated"):
        monkeypatch.setattr(jax, "device_put_replicated",
                            lambda x, devices: jax.tree.map(lambda a: jnp.stack([a] * len(devices)), x), raising=False)

    evals = []
    make_policy, params, metrics = brax_ppo.train(
        environment=BraxExcavatorEnv(env=env), num_timesteps=2_560, episode_length=64, num_envs=8, batch_size=8,
        num_minibatches=2, unroll_length=16, num_updates_per_batch=1, num_evals=1, num_eval_envs=4,
        learning_rate=3e-4, seed=0, progress_fn=lambda step, m: evals.append((step, m["eval/episode_reward"])))
    # one evaluation, after training: a second one (num_evals=2 adds one before training) compiles Brax's
    # evaluation unroll a second time (~1/3 of this test) and checks nothing more
    assert len(evals) == 1 and evals[-1][0] >= 2_560
    assert all(np.isfinite(float(r)) for _, r in evals)
    obs = jnp.zeros((1, BraxExcavatorEnv(env=env).observation_size))  # the policy's input shape; no eager reset
    action, _ = make_policy(params, deterministic=True)(obs, jax.random.PRNGKey(1))
    assert action.shape == (1, 4) and bool(jnp.all(jnp.abs(action) <= 1.0))


def test_goal_ends_the_episode_unless_goal_terminates_is_off(env):
    """At the goal the thesis' env terminates; with goal_terminates=False the episode runs on (success still 1)."""
    def at_goal(e):
        s = jax.jit(e.reset)(jax.random.PRNGKey(0))
        data = s.inner.data
        qpos = data.qpos.at[jnp.asarray(e._qadr)].set(jnp.asarray(e.goal_q))
        ctrl = data.ctrl.at[:].set(jnp.asarray(e.goal_q))
        return s.replace(inner=s.inner.replace(data=data.replace(qpos=qpos, ctrl=ctrl), q_ref=jnp.asarray(e.goal_q)))

    on = jax.jit(env.step)(at_goal(env), jnp.zeros((4,)))  # the same program as the physics-failure test's
    off_env = ExcavatorEnv(ExcavatorConfig(goal_terminates=False))
    off = jax.jit(off_env.step)(at_goal(off_env), jnp.zeros((4,)))
    for s in (on, off):
        assert float(s.info["bucket_goal_distance"]) < env.config.goal_tolerance
        assert float(s.info["success"]) == 1.0 and float(s.info["physics_failure"]) == 0.0
    assert float(on.terminated) == 1.0 and float(off.terminated) == 0.0
    assert float(off.reward) == pytest.approx(float(on.reward)) and float(off.reward) > 0.95
    # goal_bonus is paid on the step that ends the episode at the goal, and needs that ending
    bonus_env = ExcavatorEnv(ExcavatorConfig(goal_bonus=100.0))
    bonus = jax.jit(bonus_env.step)(at_goal(bonus_env), jnp.zeros((4,)))
    assert float(bonus.terminated) == 1.0
    assert float(bonus.reward) == pytest.approx(float(on.reward) + 100.0)
    assert float(bonus.info["task_reward"]) == pytest.approx(float(on.info["task_reward"]))
    with pytest.raises(ConfigError, match="goal_bonus=5.0 needs goal_terminates=true"):
        ExcavatorConfig(goal_bonus=5.0, goal_terminates=False)


def test_a_12hz_agent_sees_the_60hz_session_resampled(runs):
    """frames_per_step=5 with each action held for 5 frames reports what the 60 Hz run's rows, merged by
    ``Session.at_rate(5)``, hold: the priors fitted on resampled sessions see the PPO agent's rate. The
    dynamic features (running averages) agree within 5 %: the 12 Hz engine integrates 5-frame mean powers
    in steps of 1/12 s. (Counters are compared in test_reward_dataset: this scenario touches nothing.)"""
    from jaxprior.reward.dataset import DYNAMIC_FEATURES, Session

    k, ref = 5, runs["sat_low"]
    frames = ref["end"] - ref["end"] % k
    env5 = ExcavatorEnv(ExcavatorConfig(frames_per_step=k))
    actions = _scenarios(env5)["sat_low"][1][:frames:k]  # constant over each 5-frame block (changes at 200)
    vs = vec_reset(env5, jax.random.PRNGKey(0), 1)

    def body(vs, a):
        vs, out = vec_step(env5, vs, a[None], episode_length=T + 1)
        return vs, out.info

    _, info5 = jax.device_get(jax.jit(lambda vs: jax.lax.scan(body, vs, jnp.asarray(actions)))(vs))
    names = (*DYNAMIC_FEATURES, *scoring.COUNTERS)
    cols = {n: np.asarray(ref["info"][n][:frames]) for n in names}
    resampled = Session("sat_low", {"step": np.arange(frames), **cols}).at_rate(k)
    assert resampled.steps == frames // k == len(actions)
    for n in DYNAMIC_FEATURES:
        want, got = resampled[n], np.asarray(info5[n][:, 0])
        assert np.max(np.abs(got - want) / np.maximum(np.abs(want), 1e-6)) < 0.05, n

"""Data parallelism (jaxprior/core/parallel.py) on forced CPU devices: a run over 2 (virtual) devices, and
for core PPO over 4, matches the single-device run to float tolerance, and its arrays really are split.

Each test starts one subprocess with ``--xla_force_host_platform_device_count=N`` (the device count is fixed
when jax starts) that runs the single-device program (no mesh) and the mesh programs side by side:

* core PPO on the toy point env, with a hook whose carry is per world, over 1, 2 and 4 devices (worlds and
  carry split), the 2-device run started both from a placed single-device state and in its sharded layout
  (the 4-device program adds about 4 s of CPU to this subprocess's 14 s);
* one STRIDE behaviour's PPO + AMP chunk (``stride/curriculum.CurriculumSetup`` on the toy style env) over 1
  and 2 devices (worlds split, discriminator replicated);
* DART's world-model and actor-critic (imagination) steps over 1 and 2 devices (sampled batches split,
  parameters and replay replicated).
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest


def _start(script: str, devices: int) -> subprocess.Popen:
    flags = (os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={devices}").strip()
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(script)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _result(proc: subprocess.Popen) -> dict:
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr[-3000:]
    line = [l for l in stdout.splitlines() if l.startswith("RESULT")][-1]
    return json.loads(line[len("RESULT"):])


def _close(a, b, what, rtol=1e-4, atol=1e-5):
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=rtol, atol=atol, err_msg=what)


PPO_SCRIPT = """
    import json, jax, jax.numpy as jnp, numpy as np
    from jaxprior.core import parallel
    from jaxprior.core.ppo import Hook, PPOConfig, make_train
    from jaxprior.envs.toy import PointEnv
    assert jax.device_count() == 4, jax.devices()

    class Window(Hook):
        # a per-world carry (as the reward prior's feature window): the last 3 observations' first entries
        name = "window"

        def init_carry(self, key, num_envs):
            return jnp.zeros((num_envs, 3))

        def reward(self, state, carry, step):
            carry = jnp.concatenate([carry[:, 1:], step.obs[:, :1]], axis=1)
            return carry, -0.1 * jnp.abs(jnp.mean(carry, axis=1)), {}

    cfg = PPOConfig(num_envs=8, rollout_length=8, num_minibatches=2, update_epochs=2, episode_length=20,
                    total_env_steps=8 * 8 * 6, updates_per_chunk=3)
    out = {}
    first = None
    # one program per device count: the two 2-device starts share the compiled chunk
    for n, start in ((1, "init"), (2, "placed"), (2, "sharded"), (4, "placed")):
        if start != "sharded":
            mesh = parallel.mesh_for(n)
            ppo = make_train(cfg, PointEnv(), hooks=[Window()], mesh=mesh)
        if n == 1:
            state = first = jax.jit(ppo.init)(jax.random.PRNGKey(0))
        elif start == "placed":  # a single-device state placed on the mesh (run_ppo's initial_state path)
            state = parallel.shard_train_state(first, mesh)
        else:  # built in its sharded layout (the multi-host path of run_ppo)
            state = parallel.init_sharded(ppo.init, jax.random.PRNGKey(0), mesh)
        ms = []
        for _ in range(2):
            state, m = ppo.chunk(state, 3)
            ms.append(jax.device_get(m))
        leaf = state.worlds.obs
        out[f"{n}-{start}"] = {
            "metrics": {k: np.concatenate([x[k] for x in ms]).tolist() for k in ("policy_loss", "value_loss", "reward",
                                                                                  "entropy", "window/reward")},
            "carry": np.asarray(state.hook_carries[0]).tolist(),
            "carry_shard_rows": [s.data.shape[0] for s in state.hook_carries[0].addressable_shards],
            "params": [np.asarray(p).ravel().tolist() for p in jax.tree.leaves(state.params)],
            "world_devices": len(leaf.sharding.device_set),
            "world_shard_rows": [s.data.shape[0] for s in leaf.addressable_shards],
            "param_shard_shapes": [list(s.data.shape) for s in jax.tree.leaves(state.params)[0].addressable_shards],
        }
    print("RESULT" + json.dumps(out))
"""


def test_sharded_ppo_matches_single_device(runs):
    out = _result(runs["ppo"])
    single = out["1-init"]
    assert single["world_devices"] == 1
    for n, rows in (("2-placed", [4, 4]), ("2-sharded", [4, 4]), ("4-placed", [2, 2, 2, 2])):
        sharded = out[n]
        assert sharded["world_devices"] == len(rows) and sharded["world_shard_rows"] == rows
        assert sharded["carry_shard_rows"] == rows  # a hook's per-world carry is split with the worlds
        _close(single["carry"], sharded["carry"], f"{n} devices: hook carry")
        full = single["param_shard_shapes"][0]
        assert sharded["param_shard_shapes"] == [full] * len(rows)  # parameters replicated, whole on every device
        for k, v in single["metrics"].items():
            _close(v, sharded["metrics"][k], f"{n} devices: {k}")
        for a, b in zip(single["params"], sharded["params"]):
            _close(a, b, f"{n} devices: params")


STRIDE_SCRIPT = """
    import dataclasses, json, jax, numpy as np
    from jaxprior.core import parallel
    from jaxprior.core.ppo import PPOConfig
    from jaxprior.stride import curriculum
    from jaxprior.stride.amp import AMPConfig
    from jaxprior.stride.policy import StrideConfig
    assert jax.device_count() == 2, jax.devices()
    base = curriculum.CurriculumConfig(
        behaviours=("Run",), methods=("stride",), env="toy", max_updates=4, toy_window=2, eval_envs=4, eval_steps=4,
        ppo=PPOConfig(num_envs=8, rollout_length=8, num_minibatches=2, update_epochs=1, episode_length=16,
                      updates_per_chunk=2, policy_hidden=(16,), value_hidden=(16,)),
        amp=AMPConfig(hidden=(16,), batch_size=32, disc_steps=1, buffer_size=128),
        stride=StrideConfig(frame_size=3, goal_size=3, action_size=3, window_frames=2, gru_width=8, state_hidden=(8,),
                            state_latent=8, task_hidden=(8,), task_latent=8, codeword_dim=8, codes_per_behaviour=4,
                            max_behaviours=1, composer_hidden=(8,), decoder_hidden=(8,), critic_hidden=(8,)))
    out = {}
    for n in (1, 2):
        setup = curriculum.CurriculumSetup(dataclasses.replace(base, num_devices=n))
        ppo = setup.ppo("stride", 0, "Run")
        if n == 1:
            state = first = setup.init_state(ppo, jax.random.PRNGKey(3))
        else:  # the same start state on the mesh (run_ppo places a behaviour's initial state so)
            state = parallel.shard_train_state(first, setup.mesh)
        state, m = ppo.chunk(state, 2)
        m = jax.device_get(m)
        disc = jax.tree.leaves(state.hook_states[0].params)
        out[n] = {
            "mesh": setup.mesh is not None,
            "metrics": {k: np.asarray(m[k]).tolist() for k in ("policy_loss", "value_loss", "amp/style_reward",
                                                                 "amp/disc_loss", "amp/grad_penalty", "reward")},
            "params": [np.asarray(p).ravel().tolist() for p in jax.tree.leaves(state.params)],
            "disc": [np.asarray(p).ravel().tolist() for p in disc],
            "world_shard_rows": [s.data.shape[0] for s in state.worlds.obs.addressable_shards],
            "disc_shard_shapes": [list(s.data.shape) for s in disc[0].addressable_shards],
        }
    print("RESULT" + json.dumps(out))
"""


def test_sharded_stride_behaviour_matches_single_device(runs):
    out = _result(runs["stride"])
    single, sharded = out["1"], out["2"]
    assert not single["mesh"] and sharded["mesh"]
    assert single["world_shard_rows"] == [8] and sharded["world_shard_rows"] == [4, 4]
    assert sharded["disc_shard_shapes"] == single["disc_shard_shapes"] * 2  # the discriminator replicated
    for k, v in single["metrics"].items():
        _close(v, sharded["metrics"][k], k)
    for a, b in zip(single["params"] + single["disc"], sharded["params"] + sharded["disc"]):
        _close(a, b, "policy / discriminator params")


DART_SCRIPT = """
    import dataclasses, json, jax, numpy as np
    from experiments.dart import PRESETS
    from jaxprior.core.config import override
    from jaxprior.dart.agent import DartAgent
    assert jax.device_count() == 2, jax.devices()
    settings = ["tokenizer.base_channels=4", "tokenizer.norm_groups=2", "tokenizer.attn_resolutions=()",
                "tokenizer.perceptual_weight=0", "world_model.batch_size=4", "policy.batch_size=4",
                "world_model.num_layers=1", "policy.num_layers=1", "xla_fast_compile=true", "num_envs=1",
                "collect_epochs=1", "collect_steps=24", "policy.horizon=3", "policy.burn_in=2"]
    rng = np.random.default_rng(0)
    T = 24
    traj = dict(obs=rng.integers(0, 255, (T, 1, 64, 64, 3), dtype=np.uint8), reward=rng.normal(size=(T, 1)).astype(np.float32),
                terminated=np.arange(T)[:, None] == 9, truncated=np.zeros((T, 1), bool))
    seen = []  # (devices, per-device batch) of the frame tokens each imagined step acts on, as partitioned

    def watch(policy_fn):
        def fn(mem, tokens, key):
            jax.debug.inspect_array_sharding(tokens, callback=lambda s: seen.append(
                (len(s.device_set), s.shard_shape(tokens.shape)[0])))
            return policy_fn(mem, tokens, key)
        return fn

    out = {}
    for n in (1, 2):
        cfg = override(PRESETS["cpu"](), settings + [f"num_devices={n}"])
        # K = 4 tokens (a 2x2 grid: 5 down-samplings) keeps the imagination's compile short
        cfg = dataclasses.replace(cfg, tokenizer=dataclasses.replace(cfg.tokenizer, num_down=5, channel_mult=(1,) * 6))
        agent = DartAgent(cfg)
        policy_fn = agent.policy.policy_fn
        agent.policy.policy_fn = lambda *a, **k: watch(policy_fn(*a, **k))
        traj["action"] = (np.arange(T)[:, None] % agent.num_actions).astype(np.int32)
        if n == 1:
            state = first = agent.init(jax.random.PRNGKey(0))
        else:  # the same initial state in the mesh's layout (as a restored checkpoint is placed)
            state = agent.place(first)
        replay = agent._add(state.replay, traj)
        cache = agent.encode_replay(state.tokenizer, replay)
        wm_metrics, ac_metrics = [], []
        wms, pol = state.world_model, state.policy
        for i in range(2):
            k = jax.random.PRNGKey(10 + i)
            wms, m = agent.world_model_step_cached(wms, cache, replay, k)
            wm_metrics.append({a: float(b) for a, b in m.items()})
            pol, m = agent.actor_critic_step_cached(pol, wms.params, cache, replay, k)
            ac_metrics.append({a: float(b) for a, b in m.items()})
        leaf = jax.tree.leaves(wms.params)[0]
        out[n] = {
            "mesh": agent.mesh is not None,
            "wm": wm_metrics, "ac": ac_metrics,
            "wm_params": [np.asarray(p).ravel().tolist() for p in jax.tree.leaves(wms.params)],
            "pol_params": [np.asarray(p).ravel().tolist() for p in jax.tree.leaves(pol.params)],
            "imagined": sorted(set(seen)),
            "param_shards": [list(s.data.shape) for s in leaf.addressable_shards],
            "replay_shards": [list(s.data.shape) for s in replay.frames.addressable_shards],
            "env_devices": len(state.env.obs.sharding.device_set),
        }
        seen.clear()
    print("RESULT" + json.dumps(out))
"""


def test_sharded_dart_steps_match_single_device(runs):
    out = _result(runs["dart"])
    single, sharded = out["1"], out["2"]
    assert not single["mesh"] and sharded["mesh"]
    b = 4  # policy.batch_size
    assert single["imagined"] == [[1, b]]
    assert sharded["imagined"] == [[2, b // 2]]  # every imagined step's batch split over the 2 devices
    assert sharded["param_shards"] == single["param_shards"] * 2  # parameters replicated
    assert sharded["replay_shards"] == single["replay_shards"] * 2  # the replay replicated
    assert sharded["env_devices"] == 1  # collection's emulator carry stays on one device
    for part in ("wm", "ac"):
        for i, (m1, m2) in enumerate(zip(single[part], sharded[part])):
            for key in m1:
                _close(m1[key], m2[key], f"{part} step {i}: {key}", rtol=2e-4, atol=2e-5)
    for a, c in zip(single["wm_params"] + single["pol_params"], sharded["wm_params"] + sharded["pol_params"]):
        _close(a, c, "world-model / policy params", rtol=2e-4, atol=2e-5)


@pytest.fixture(scope="module")
def runs():
    """The three comparisons, started together (each is mostly single-threaded compilation, so on two
    cores they overlap); each test waits for its own."""
    procs = {"ppo": _start(PPO_SCRIPT, 4), "stride": _start(STRIDE_SCRIPT, 2), "dart": _start(DART_SCRIPT, 2)}
    yield procs
    for proc in procs.values():
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_distributed_settings_must_be_complete(monkeypatch):
    from jaxprior.core import parallel

    for k in ("JAXPRIOR_COORDINATOR", "JAXPRIOR_NUM_PROCESSES", "JAXPRIOR_PROCESS_ID",
              "JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID"):
        monkeypatch.delenv(k, raising=False)
    assert parallel.initialize_distributed() is False
    monkeypatch.setenv("JAXPRIOR_COORDINATOR", "localhost:1234")
    with pytest.raises(ValueError, match="JAXPRIOR_NUM_PROCESSES"):
        parallel.initialize_distributed()


def test_world_axis_must_divide_devices():
    import jax
    from jax.sharding import Mesh

    from jaxprior.core import parallel
    from jaxprior.core.ppo import PPOConfig, make_train
    from jaxprior.envs.toy import PointEnv

    # a fake 3-device mesh description is enough to hit the divisibility check
    class FakeMesh:
        shape = {parallel.BATCH_AXIS: 3}

    ppo = make_train(PPOConfig(num_envs=8, rollout_length=4, num_minibatches=2), PointEnv())
    abstract = jax.eval_shape(ppo.init, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"ppo.num_envs = 8 .* multiple of 3 \(e.g. ppo.num_envs=6\)"):
        parallel._check_divisible(abstract, FakeMesh())
    with pytest.raises(ValueError, match=r"^policy.batch_size = 10 is split over 3 devices; expected a multiple of 3"):
        parallel.check_batch(FakeMesh(), "policy.batch_size", 10)
    parallel.check_batch(FakeMesh(), "policy.batch_size", 12)
    parallel.check_batch(None, "policy.batch_size", 7)  # no mesh: one device divides everything
    assert isinstance(parallel.make_mesh(1), Mesh)
    assert np.asarray(parallel.make_mesh(1).devices).size == 1
    assert parallel.mesh_for(1) is None
    with pytest.raises(ValueError, match=r"^num_devices = 99: expected 0 \(all devices\) or 1\.\."):
        parallel.mesh_for(99)
    # 0 = every visible device; a single visible device gives no mesh (the single-device program)
    assert (parallel.mesh_for(0) is None) == (jax.device_count() == 1)

"""Replay the Task-only policy whose evaluation diverged (docs/results/ch2_task_budget_20261218.md, section 2).

Loads ``ch2_task_budget_20261218_physics_failure_policy_147456.npz`` (params and observation normaliser, saved
by ``scripts/ch2/task_budget_probe.py``), runs its deterministic policy in one world of the calibrated excavator, and
prints the first step whose state is not finite, the first step at which any degree of freedom moves faster
than 100 (m/s or rad/s), which body that degree of freedom belongs to, and its velocities around that step.

    python -m scripts.ch2.replay_physics_failure [--steps 300]
"""

import dataclasses
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

from experiments.reward import medium
from jaxprior.core.commands import ArgumentParser
from jaxprior.core.env import vec_reset, vec_step
from jaxprior.core.ppo import make_train
from jaxprior.envs.excavator.env import ExcavatorConfig, ExcavatorEnv
from jaxprior.reward import operators

#: The policy whose evaluation diverged, saved by scripts/ch2/task_budget_probe.py.
POLICY = pathlib.Path(__file__).resolve().parents[2] / "docs" / "results" / "ch2_task_budget_20261218_physics_failure_policy_147456.npz"

def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m scripts.ch2.replay_physics_failure", description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300, help="steps to replay (default 300)")
    ap.add_argument("--policy", default=str(POLICY), help="the saved policy (default: the committed one)")
    args = ap.parse_args(argv)

    env = ExcavatorEnv(ExcavatorConfig(), engine=operators.engine_params("thesis"))
    ppo = make_train(dataclasses.replace(medium().ppo, episode_length=1400, total_env_steps=602112), env)
    template = jax.jit(ppo.init)(jax.random.PRNGKey(0))
    saved = np.load(args.policy)
    tree = (template.params, template.obs_stats)
    leaves = [jnp.asarray(saved[jax.tree_util.keystr(k)]) for k, _ in jax.tree_util.tree_leaves_with_path(tree)]
    params, stats = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(tree), leaves)


    def body(vs, _):
        vs2, out = vec_step(env, vs, ppo.act(params, stats, vs.env.obs), episode_length=1400)
        return vs2, (jnp.abs(vs.env.inner.data.qvel[0]), out.info["physics_failure"][0])


    vs = vec_reset(env, jax.random.PRNGKey(1000), 1)
    _, (speed, failed) = jax.device_get(jax.jit(lambda v: jax.lax.scan(body, v, None, length=args.steps))(vs))
    print("first non-finite step:", int(np.argmax(failed > 0)) if (failed > 0).any() else None)
    fast = (speed > 100).any(axis=1)
    if fast.any():
        t = int(np.argmax(fast))
        dof = int(np.argmax(speed[t]))
        # arm joints first (4 dofs), then one free joint (6 dofs: 3 linear, 3 angular) per object
        name = "arm" if dof < 4 else env.object_names[(dof - 4) // 6]
        lo = 4 + 6 * ((dof - 4) // 6) if dof >= 4 else 0
        print(f"first step with a dof faster than 100: {t}, dof {dof} ({name})")
        for k in range(max(0, t - 3), min(len(speed), t + 2)):
            print(k, "arm |qdot|", np.round(speed[k][:4], 2), f"{name} |v|, |w|", np.round(speed[k][lo:lo + 6], 1))
        print("largest |qvel| per 20 steps after it:", [f"{speed[k].max():.3g}" for k in range(t, len(speed), 20)])
    return 0


if __name__ == "__main__":
    sys.exit(main())

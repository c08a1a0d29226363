"""Chapter 2 on both physics engines (MJX and MuJoCo's C engine): the same scripted operator sessions, side by side.

1. The calibrated operator population of the ``cpu``/``medium`` presets (40 sessions, seed 0, calibration thesis)
   is simulated on each engine (``operators.make_dataset`` with ``ExcavatorConfig(physics=...)``); per session
   the Table 2.2 counters (every counter of ``events.COUNTERS`` and the bucket self-contacts), the score, the
   length and the expert/novice statistics of ``ch2_calibrated_dataset_stats.summary`` (torque, power, fuel
   against the thesis' expert ranges) are compared.
2. The Task-only policy whose MJX evaluation diverged on a knocked pole (``scripts/ch2/replay_physics_failure.py``)
   is replayed for 300 steps on each engine: first non-finite step (physics failure) and the largest speed.

    python -m scripts.ch2.compare_physics_engines OUT.json
"""

import dataclasses
import json
import pathlib
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.reward import medium
from jaxprior.core.commands import ArgumentParser
from jaxprior.core.env import vec_reset, vec_step
from jaxprior.core.ppo import make_train
from jaxprior.envs.excavator import events
from jaxprior.envs.excavator.env import EXTRA_COUNTERS, ExcavatorConfig, ExcavatorEnv
from jaxprior.reward import operators
from jaxprior.reward.dataset import load_dataset
from scripts.ch2.dataset_group_stats import summary
from scripts.ch2.replay_physics_failure import POLICY

ENGINES = ("mujoco", "mjx")


def sessions(d):
    """Per session of the dataset ``d``: its counters, score, length and expert flag."""
    ds = load_dataset(d)
    rows = {}
    for sid in ds.ids:
        tot = ds[sid].counter_totals()
        rows[sid] = {"counters": {c: float(tot[c]) for c in (*events.COUNTERS, *EXTRA_COUNTERS) if c in tot},
                     "score": float(ds.index[sid].score), "steps": int(ds.index[sid].steps),
                     "expert": bool(ds.index[sid].expert)}
    return rows


def replay(engine, steps=300):
    """Replay the saved Task-only policy on ``engine``: first physics failure, speeds, poles, goal distance."""
    env = ExcavatorEnv(ExcavatorConfig(physics=engine), engine=operators.engine_params("thesis"))
    ppo = make_train(dataclasses.replace(medium().ppo, episode_length=1400, total_env_steps=602112), env)
    template = jax.jit(ppo.init)(jax.random.PRNGKey(0))
    saved = np.load(POLICY)
    tree = (template.params, template.obs_stats)
    leaves = [jnp.asarray(saved[jax.tree_util.keystr(k)]) for k, _ in jax.tree_util.tree_leaves_with_path(tree)]
    params, stats = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(tree), leaves)

    def body(vs, _):
        vs2, o = vec_step(env, vs, ppo.act(params, stats, vs.env.obs), episode_length=1400)
        return vs2, (jnp.abs(vs.env.inner.data.qvel[0]), o.info["physics_failure"][0],
                     o.info["total_poles_fell"][0], o.info["total_poles_touched"][0], o.info["bucket_goal_distance"][0])

    vs = vec_reset(env, jax.random.PRNGKey(1000), 1)
    _, (speed, failed, fell, touched, dist) = jax.device_get(jax.jit(lambda v: jax.lax.scan(body, v, None, length=steps))(vs))
    first_fail = int(np.argmax(failed > 0)) if (failed > 0).any() else None
    fast = (speed > 100).any(axis=1)
    return {"steps": steps, "first_physics_failure_step": first_fail,
            "first_step_faster_than_100": int(np.argmax(fast)) if fast.any() else None,
            "max_speed": float(np.nanmax(speed)), "poles_fell_by_step": {int(t): float(fell[t]) for t in (50, 100, 150, 299)},
            "poles_touched_by_step": {int(t): float(touched[t]) for t in (50, 100, 150, 299)},
            "bucket_goal_distance_at": {int(t): float(dist[t]) for t in (50, 100, 150, 299)}}


def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m scripts.ch2.compare_physics_engines", description=__doc__.splitlines()[0])
    ap.add_argument("out", help="JSON file to write")
    args = ap.parse_args(argv)
    out: dict = {"engines": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for e in ENGINES:
            t = time.perf_counter()
            d = f"{tmp}/{e}"
            operators.make_dataset(d, operators=40, seed=0, progress=False, calibration="thesis",
                                   env_config=ExcavatorConfig(physics=e))
            s = summary(d)
            out["engines"][e] = {"dataset_s": time.perf_counter() - t, "sessions": sessions(d),
                                 "groups": s["groups"], "inside": s["fraction_inside_thesis_expert_range"]}
            print(e, "dataset", round(out["engines"][e]["dataset_s"], 1), "s", flush=True)
    for e in ENGINES:
        t = time.perf_counter()
        out["engines"][e]["replay"] = replay(e)
        out["engines"][e]["replay"]["wall_s"] = time.perf_counter() - t
        print(e, "replay", out["engines"][e]["replay"], flush=True)

    a, b = out["engines"]["mujoco"]["sessions"], out["engines"]["mjx"]["sessions"]
    ids = sorted(set(a) & set(b))
    same_counters = [sid for sid in ids if a[sid]["counters"] == b[sid]["counters"]]
    same_score = [sid for sid in ids if a[sid]["score"] == b[sid]["score"]]
    per_counter = {c: float(np.mean([a[s]["counters"].get(c) == b[s]["counters"].get(c) for s in ids]))
                   for c in a[ids[0]]["counters"]}
    out["comparison"] = {
        "sessions_both": len(ids), "only_mujoco": sorted(set(a) - set(b)), "only_mjx": sorted(set(b) - set(a)),
        "share_all_counters_equal": len(same_counters) / len(ids), "share_score_equal": len(same_score) / len(ids),
        "share_per_counter_equal": per_counter,
        "score_abs_diff_mean": float(np.mean([abs(a[s]["score"] - b[s]["score"]) for s in ids])),
        "steps_abs_diff_mean": float(np.mean([abs(a[s]["steps"] - b[s]["steps"]) for s in ids])),
        "totals_over_sessions": {e: {c: float(sum(out["engines"][e]["sessions"][s]["counters"].get(c, 0) for s in ids))
                                     for c in a[ids[0]]["counters"]} for e in ENGINES},
    }
    pathlib.Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out["comparison"], indent=1))
    for e in ENGINES:
        g = out["engines"][e]["groups"]["expert"]
        print(e, "expert", {k: (round(g[k]["mean"], 2), [round(x, 2) for x in g[k]["ci95"]]) for k in ("torque_pct", "power_pct", "fuel_lph", "score")},
              "inside", out["engines"][e]["inside"]["expert"])
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Raw physics steps/s of the excavator and the humanoid under MJX's two implementations (``impl=jax|warp``).

Isolates the simulator from everything an env adds (set-points, rewards, resets): per model and world count,
``mjx.put_model(m, impl=IMPL)`` and one ``mjx.make_data`` broadcast to ``N`` worlds whose joint positions
differ by a small seeded noise, then one jitted ``lax.scan`` of ``--steps`` calls of ``vmap(mjx.step)``
with the actuators driven by seeded uniform controls. Compilation is reported apart; the rate is the median
of ``--repeats`` timed calls after one warm-up (``block_until_ready``).

Models: the excavator of :class:`jaxprior.envs.excavator.ExcavatorEnv` (its MJCF, 240 Hz physics) and Brax's
``humanoid.xml`` with the solver settings Brax's ``humanoid`` env uses on the MJX backend (Newton, one
iteration, four line-search iterations, Euler damping off; read from ``brax/envs/humanoid.py``). An ``impl``
that cannot be loaded here (``warp`` needs the ``warp-lang`` and ``mujoco-warp`` packages) or fails for a model
is recorded with its error instead of figures; the rest still runs.

Usage: ``python -m benchmarks.mjx_impls --impl jax|warp [--worlds 1 256 4096 32768] [--steps N] [--repeats 3]
[--models excavator humanoid]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
import traceback


def models(names=("excavator", "humanoid")) -> dict:
    import mujoco

    from jaxprior.envs.excavator import ExcavatorConfig, ExcavatorEnv

    out = {"excavator": ExcavatorEnv(ExcavatorConfig()).mj_model} if "excavator" in names else {}
    if "humanoid" not in names:
        return out
    try:
        from etils import epath

        m = mujoco.MjModel.from_xml_path(str(epath.resource_path("brax") / "envs/assets/humanoid.xml"))
        m.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
        m.opt.disableflags = m.opt.disableflags | mujoco.mjtDisableBit.mjDSBL_EULERDAMP
        m.opt.iterations, m.opt.ls_iterations = 1, 4
        out["humanoid"] = m
    except Exception as err:  # brax missing: the humanoid is recorded as unavailable
        out["humanoid"] = err
    return out


def measure(m, impl: str, worlds: int, steps: int, repeats: int, seed: int = 0) -> dict:
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    mx = mjx.put_model(m, impl=impl)
    d0 = mjx.make_data(m, impl=impl)
    key = jax.random.PRNGKey(seed)
    noise = 0.01 * jax.random.normal(key, (worlds, m.nq))
    batch = jax.vmap(lambda n: d0.replace(qpos=d0.qpos + n))(noise)
    step = jax.vmap(mjx.step, in_axes=(None, 0))

    def rollout(d, k):
        def body(d, k):
            u = jax.random.uniform(k, (worlds, m.nu), minval=-1.0, maxval=1.0)
            d = step(mx, d.replace(ctrl=u))
            return d, jnp.mean(d.qvel)
        return jax.lax.scan(body, d, jax.random.split(k, steps))

    t0 = time.perf_counter()
    compiled = jax.jit(rollout).lower(batch, key).compile()
    compile_s = time.perf_counter() - t0
    d, _ = jax.block_until_ready(compiled(batch, jax.random.PRNGKey(seed + 1)))
    times = []
    for r in range(repeats):
        t = time.perf_counter()
        d, v = jax.block_until_ready(compiled(d, jax.random.PRNGKey(seed + 2 + r)))
        times.append(time.perf_counter() - t)
    wall = statistics.median(times)
    return {"worlds": worlds, "steps_per_call": steps, "compile_s": compile_s, "call_s_median": wall,
            "call_s_all": times, "physics_steps_per_s": worlds * steps / wall,
            "sim_seconds_per_wall_second": worlds * steps * float(m.opt.timestep) / wall,
            "finite": bool(jnp.isfinite(v).all())}


def run(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--impl", choices=("jax", "warp"), default="jax")
    p.add_argument("--worlds", type=int, nargs="+", default=[1, 256, 4096])
    p.add_argument("--steps", type=int, default=0, help="physics steps per timed call (0: 2**17 / worlds, within 16..256)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--models", nargs="+", choices=("excavator", "humanoid"), default=["excavator", "humanoid"])
    args = p.parse_args(argv)
    if min(args.worlds) < 1 or args.repeats < 1 or args.steps < 0:
        raise SystemExit(f"mjx_impls: --worlds, --repeats must be >= 1 and --steps >= 0, got {vars(args)}")
    figures: dict = {}
    for name, m in models(args.models).items():
        rows = []
        if isinstance(m, Exception):
            figures[name] = {"error": f"model not loaded: {type(m).__name__}: {m}"}
            print(f"{name}: {figures[name]['error']}", flush=True)
            continue
        figures[name] = {"nq": int(m.nq), "nv": int(m.nv), "nu": int(m.nu), "ngeom": int(m.ngeom),
                         "timestep": float(m.opt.timestep), "rows": rows}
        for n in args.worlds:
            steps = args.steps or max(16, min(256, 2 ** 17 // n))
            try:
                row = measure(m, args.impl, n, steps, args.repeats, args.seed)
                print(f"{name} impl={args.impl} worlds={n}: {row['physics_steps_per_s']:.0f} physics steps/s "
                      f"(compile {row['compile_s']:.1f} s)", flush=True)
            except Exception as err:  # e.g. warp not installed, or a model feature an impl lacks
                row = {"worlds": n, "error": f"{type(err).__name__}: {err}",
                       "traceback": traceback.format_exc(limit=4)}
                print(f"{name} impl={args.impl} worlds={n}: {row['error']}", flush=True)
                rows.append(row)
                break  # the same error at every size
            rows.append(row)
    from benchmarks.common import write_result

    write_result(f"mjx_impls_{args.impl}", vars(args), figures)
    return figures


if __name__ == "__main__":
    run()

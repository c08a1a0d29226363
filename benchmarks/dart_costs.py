"""What XLA says DART's three training steps cost, compiled on this machine without running them (issue #38.1).

For a preset (default ``paper``), the tokenizer step, the world-model step and the imagination + actor-critic
step of :class:`jaxprior.dart.agent.DartAgent` (the cached variants, as the trainer runs them with
``token_cache``) are lowered on abstract inputs (:meth:`DartAgent.abstract_state`: no emulator is stepped,
nothing is executed) and compiled with the backend's full optimisation (``xla_fast_compile`` off). Reported
per step:

* ``flops`` and ``bytes_accessed`` of ``Compiled.cost_analysis()``. XLA counts the body of a ``while`` loop
  once, whatever its trip count, so for the actor-critic step they are lower bounds (``lower_bound``);
* from the optimised HLO (``Compiled.as_text()``): the instructions of the entry computation, and every
  ``while`` loop with its known trip count and the instructions of one iteration of its body ("ops": fusions,
  custom calls, copies, ...; ``parameter``, ``constant``, ``tuple``, ``get-tuple-element`` and ``bitcast`` are
  free and not counted; a nested loop counts as its trip count times its own body). For the imagination, the
  loop over the ``horizon`` imagined steps gives ``ops_per_imagined_step``: how many dependent compiled
  operations one imagined step chains (on a GPU each is at least one kernel launch).

The same program is compiled for the GPU (modulo the backend's fusion decisions), so these figures are the
CPU proxy of the GPU's memory traffic and launch count. ``--set key=value`` overrides the preset (e.g.
``--set tokenizer.dtype=bfloat16``); ``--name`` names the record (``dart_costs_<name>``).

Usage: ``python -m benchmarks.dart_costs [--preset paper] [--parts tokenizer world_model actor_critic]
[--set key=value ...] [--name before]``.
"""

from __future__ import annotations

import argparse
import re
import time

FREE = {"parameter", "constant", "tuple", "get-tuple-element", "bitcast"}
_COMP = re.compile(r"^(ENTRY\s+)?%?([\w.\-]+)\s.*\{\s*$")
_INSTR = re.compile(r"^\s+(?:ROOT\s+)?%?[\w.\-]+\s*=\s*(?:\([^=]*?\)|[\w\[\]{},:.\s]*?)\s([a-z][\w\-]*)\(")


def parse_hlo(text: str) -> tuple[str, dict]:
    """(entry computation name, {computation: [instruction lines]}) of an HLO module's text."""
    comps, entry, cur = {}, None, None
    for line in text.splitlines():
        if cur is None:
            m = _COMP.match(line)
            if m and not line.startswith(" "):
                cur = m.group(2)
                comps[cur] = []
                if m.group(1):
                    entry = cur
            continue
        if line.startswith("}"):
            cur = None
            continue
        comps[cur].append(line)
    return entry, comps


def _opcode(line: str) -> str | None:
    m = _INSTR.match(re.sub(r"/\*.*?\*/", "", line.split(", metadata=")[0]))
    return m.group(1) if m else None


def _attr(line: str, key: str) -> str | None:
    m = re.search(key + r"=%?([\w.\-]+)", line)
    return m.group(1) if m else None


def _trip(line: str, comps: dict) -> int | None:
    """A loop's trip count: the backend's ``known_trip_count`` (GPU), else the constant bound of its condition
    ``i < N`` (the CPU backend gives only the induction variable; JAX's scans and fori_loops count 0..N-1)."""
    m = re.search(r'"known_trip_count"\s*:\s*\{\s*"n"\s*:\s*"(\d+)"', line)
    if m:
        return int(m.group(1))
    cond = comps.get(_attr(line, "condition"), [])
    consts = [int(c) for l in cond for c in re.findall(r"s32\[\]\s+constant\((\d+)\)", l)]
    if any("direction=LT" in l for l in cond) and len(consts) == 1:
        return consts[0]
    return None


def count_ops(comps: dict, name: str, loops: list, depth: int = 0) -> int:
    """Ops executed by one run of computation ``name``: nested loops expanded by their trip count (unknown: 1),
    calls inlined, a conditional counted by its largest branch. Appends each loop met to ``loops``."""
    total = 0
    for line in comps.get(name, []):
        op = _opcode(line)
        if op is None or op in FREE:
            continue
        if op == "while":
            body, trip = _attr(line, "body"), _trip(line, comps)
            inner = count_ops(comps, body, loops, depth + 1)
            loops.append({"body": body, "trip_count": trip, "ops_per_iteration": inner, "depth": depth})
            total += inner * (trip or 1)
        elif op == "call":
            total += count_ops(comps, _attr(line, "to_apply"), loops, depth)
        elif op == "conditional":
            m = re.search(r"branch_computations=\{([^}]*)\}", line)
            names = [b.strip().lstrip("%") for b in m.group(1).split(",")] if m else []
            names += [n for n in (_attr(line, "true_computation"), _attr(line, "false_computation")) if n]
            total += max([count_ops(comps, b, [], depth) for b in names] or [1])
        else:
            total += 1
    return total


def hlo_summary(text: str, horizon: int | None = None) -> dict:
    entry, comps = parse_hlo(text)
    loops: list = []
    total = count_ops(comps, entry, loops)
    out = {"entry_ops": sum(1 for l in comps.get(entry, []) if (_opcode(l) or "parameter") not in FREE),
           "ops_executed": total, "while_loops": loops}
    if horizon:
        cands = [l for l in loops if l["trip_count"] == horizon]
        if cands:
            out["ops_per_imagined_step"] = max(l["ops_per_iteration"] for l in cands)
    return out


def run(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="paper")
    p.add_argument("--game", default="Pong")
    p.add_argument("--parts", nargs="+", choices=("tokenizer", "world_model", "actor_critic"),
                   default=["tokenizer", "world_model", "actor_critic"])
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="key=value")
    p.add_argument("--name", default="", help="record name suffix (dart_costs_<name>)")
    p.add_argument("--hlo-dir", default="", help="also write each optimised HLO text here")
    args = p.parse_args(argv)
    import jax
    import jax.numpy as jnp

    import experiments
    from jaxprior.core.config import override
    from jaxprior.dart.agent import DartAgent

    cfg = override(experiments.get("dart", args.preset), [f"game={args.game}", "xla_fast_compile=false"]
                   + list(args.overrides))
    agent = DartAgent(cfg)
    cfg = agent.config
    st = agent.abstract_state()
    cache = jax.ShapeDtypeStruct((cfg.num_envs, cfg.capacity, cfg.world_model.tokens_per_frame), jnp.int32)
    key = jax.ShapeDtypeStruct((2,), jnp.uint32)
    specs = {
        "tokenizer": (agent.tokenizer_step, (st.tokenizer, st.replay, key)),
        "world_model": (agent.world_model_step_cached, (st.world_model, cache, st.replay, key)),
        "actor_critic": (agent.actor_critic_step_cached, (st.policy, st.world_model.params, cache, st.replay, key)),
    }
    figures = {}
    for name in args.parts:
        fn, a = specs[name]
        t = time.perf_counter()
        compiled = fn.lower(*a).compile()
        compile_s = time.perf_counter() - t
        cost = compiled.cost_analysis()
        if isinstance(cost, (list, tuple)):
            cost = cost[0] if cost else {}
        text = compiled.as_text()
        if args.hlo_dir:
            import pathlib

            pathlib.Path(args.hlo_dir).mkdir(parents=True, exist_ok=True)
            (pathlib.Path(args.hlo_dir) / f"{name}.hlo.txt").write_text(text)
        summary = hlo_summary(text, cfg.policy.horizon if name == "actor_critic" else None)
        figures[name] = {"compile_s": compile_s, "flops": float(cost.get("flops", float("nan"))),
                         "bytes_accessed": float(cost.get("bytes accessed", float("nan"))),
                         "gbytes_accessed": float(cost.get("bytes accessed", float("nan"))) / 1e9,
                         "lower_bound": name == "actor_critic", **summary}
        extra = f", {summary['ops_per_imagined_step']} ops per imagined step" if "ops_per_imagined_step" in summary else ""
        print(f"{name}: {figures[name]['flops'] / 1e9:.1f} GFLOP, {figures[name]['gbytes_accessed']:.2f} GB accessed, "
              f"{summary['ops_executed']} ops executed{extra} (compile {compile_s:.0f} s)", flush=True)
    from benchmarks.common import write_result

    write_result("dart_costs" + (f"_{args.name}" if args.name else ""), vars(args), figures)
    return figures


if __name__ == "__main__":
    run()

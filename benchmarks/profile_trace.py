"""Where the device time of a compiled step goes, by named scope, from a JAX profiler trace.

``profile(label, compiled, call, n, out_dir)`` runs ``call()`` (which must call the AOT-compiled executable
``compiled`` and block on its result) ``n`` times under :func:`jax.profiler.trace` with a Perfetto trace,
then sums the duration of every device op event (GPU kernels; on CPU the XLA thunks) by the JAX named
scopes in its HLO op's ``op_name`` metadata (read from ``compiled.as_text()``: the trace names each event's
``hlo_module`` and ``hlo_op``). Only the scope names in ``scopes`` are kept in the key, so
``jit(chunk)/while/body/ppo_sgd/while/body/...`` counts under ``ppo_sgd``, and nested known scopes join
with ``/`` (``ppo_rollout/policy``). Ops outside every known scope count as ``(other)``.

Returned per label: wall seconds per call, device-busy seconds per call (sum of op durations / n: on a GPU
well under the wall time means launch gaps and host work), the same per scope with its share and its op count
(on a GPU each op is a kernel launch, so for small batches the count is what the time follows; on the CPU
the count of XLA thunks is a proxy for it), the op count per call, and the ten most expensive ops by name. A fusion's metadata is that of its root op, so
scope attribution is exact only up to fusions that straddle two scopes.

The scopes are set in the library (``jax.named_scope`` costs nothing at run time): PPO's iteration
(:meth:`jaxprior.core.ppo.PPO.update`) and DART's imagination and actor-critic step.
"""

from __future__ import annotations

import collections
import glob
import gzip
import json
import os
import re
import shutil
import time

import jax

PPO_SCOPES = ("ppo_rollout", "policy", "env_step", "hook_reward", "ppo_gae", "ppo_sgd", "ppo_post_update",
              "hook_update")
DART_SCOPES = ("context_tokens", "burn_in", "imagine", "wm_prefill", "wm_refresh", "policy_act", "wm_action", "wm_tokens",
               "ac_loss", "ac_optimizer")

_CONTROL_RE = re.compile(r"^(while|conditional|call)(\.\d+)?$")
_OP_RE = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=.*?metadata=\{[^}]*op_name=\"([^\"]*)\"")


def op_names(hlo_text: str) -> tuple[str, dict]:
    """(module name, {hlo op name: op_name metadata}) of a compiled module's text."""
    m = re.search(r"HloModule\s+([\w.\-]+)", hlo_text)
    module = m.group(1) if m else ""
    table = {}
    for line in hlo_text.splitlines():
        hit = _OP_RE.match(line)
        if hit:
            table[hit.group(1)] = hit.group(2)
    return module, table


def _scope_key(op_name: str, scopes) -> str:
    parts = [p for p in op_name.split("/") if p in scopes]
    return "/".join(parts) if parts else "(other)"


def _events(trace_dir: str):
    files = sorted(glob.glob(os.path.join(trace_dir, "plugins", "profile", "*", "*perfetto_trace.json.gz")))
    if not files:
        files = sorted(glob.glob(os.path.join(trace_dir, "plugins", "profile", "*", "*.trace.json.gz")))
    if not files:
        raise FileNotFoundError(f"profile_trace: no trace file under {trace_dir}/plugins/profile")
    data = json.load(gzip.open(files[-1]))
    return data["traceEvents"] if isinstance(data, dict) else data


def summarize(trace_dir: str, hlo_texts, scopes, n_calls: int) -> dict:
    """Device time by scope from the trace in ``trace_dir`` (see the module docstring)."""
    tables = dict(op_names(t) for t in hlo_texts)
    events = _events(trace_dir)
    proc = {e["pid"]: e.get("args", {}).get("name", "") for e in events
            if e.get("ph") == "M" and e.get("name") == "process_name"}
    threads = {(e["pid"], e.get("tid")): e.get("args", {}).get("name", "") for e in events
               if e.get("ph") == "M" and e.get("name") == "thread_name"}
    gpu_pids = {pid for pid, name in proc.items() if "GPU" in name or ("/device:" in name and "CPU" not in name)}
    # On a GPU keep the kernels on the stream lines only: the device process also has derived lines
    # ("XLA Modules", "XLA Ops", "Steps") that repeat the same time.
    streams = {key for key, name in threads.items() if key[0] in gpu_pids and "stream" in name.lower()}
    by_scope, by_kernel, ops_by_scope = collections.Counter(), collections.Counter(), collections.Counter()
    count, busy = 0, 0.0
    for e in events:
        if e.get("ph") != "X" or "dur" not in e:
            continue
        args = e.get("args") or {}
        if gpu_pids:
            if e.get("pid") not in gpu_pids or (streams and (e["pid"], e.get("tid")) not in streams):
                continue
        elif "hlo_op" not in args:
            continue
        op = args.get("hlo_op", "")
        if not gpu_pids and _CONTROL_RE.match(op):
            continue  # CPU: a loop / branch / call thunk's event spans its body's events (counted themselves)
        module = args.get("hlo_module", "")
        name = tables.get(module, {}).get(op)
        if name is None:  # module names can carry a suffix in the trace; try every table
            name = next((t[op] for t in tables.values() if op in t), "")
        dur = float(e["dur"]) * 1e-6
        by_scope[_scope_key(name, scopes)] += dur
        ops_by_scope[_scope_key(name, scopes)] += 1
        by_kernel[e.get("name", op)[:80]] += dur
        busy += dur
        count += 1
    per = max(1, n_calls)
    return {
        "device_busy_s_per_call": busy / per,
        "ops_per_call": count / per,
        "scopes_s_per_call": {k: v / per for k, v in by_scope.most_common()},
        "scope_share": {k: v / busy for k, v in by_scope.most_common()} if busy else {},
        "scope_ops_per_call": {k: v / per for k, v in ops_by_scope.most_common()},
        "top_kernels_s_per_call": {k: v / per for k, v in by_kernel.most_common(10)},
        "gpu_trace": bool(gpu_pids),
    }


def profile(label: str, compiled, call, n: int, out_dir: str, scopes, keep_trace: bool = False) -> dict:
    """Time ``call()`` ``n`` times under the profiler and summarise (module docstring)."""
    trace_dir = os.path.join(out_dir, f"trace_{label}")
    shutil.rmtree(trace_dir, ignore_errors=True)
    call()  # warm
    t = time.perf_counter()
    for _ in range(n):
        call()
    wall = (time.perf_counter() - t) / n
    with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
        for _ in range(n):
            call()
    out = {"wall_s_per_call": wall, **summarize(trace_dir, [compiled.as_text()], scopes, n)}
    if not keep_trace:
        shutil.rmtree(trace_dir, ignore_errors=True)
    return out


def print_summary(label: str, s: dict) -> None:
    print(f"--- {label}: wall {s['wall_s_per_call'] * 1e3:.1f} ms/call, device busy "
          f"{s['device_busy_s_per_call'] * 1e3:.1f} ms, {s['ops_per_call']:.0f} ops/call (gpu trace: {s['gpu_trace']})")
    for k, v in s["scopes_s_per_call"].items():
        print(f"    {k:40s} {v * 1e3:9.2f} ms  {100 * s['scope_share'][k]:5.1f} %  {s['scope_ops_per_call'][k]:8.0f} ops")
    print("    top kernels:")
    for k, v in s["top_kernels_s_per_call"].items():
        print(f"      {v * 1e3:8.2f} ms  {k}")

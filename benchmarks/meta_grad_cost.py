"""Cost of one MAML meta-step against a plain forward + backward pass on the same images, per preset.

    uv run python benchmarks/meta_grad_cost.py [--presets smoke cpu paper] [--vmap] [--min-time 3] [--out PATH]

For each preset (the baseline preset's external encoder, the meta-train preset's K, meta-batch, support and
query sizes) on synthetic images (the cost does not depend on pixel values or on training):
  plain        jax.value_and_grad of the view loss on all T x (support + query) images at once, + the same Adam
               update (what one adaptation / training step of this encoder costs on that many images);
  first-order  `meta.make_meta_step(..., first_order=True)` on a meta-batch of T tasks;
  second-order the same, second order (jax.grad through the inner jax.grad);
  remat        second order with `jax.checkpoint` on each inner step;
  vmap         second order with the tasks vmapped (task_groups=None) instead of mapped (--vmap; slow on CPU).
Compile time (the first call: tracing + XLA) is reported apart from the median warm step. Ratios are to
`plain`, measured in the same process. Writes benchmarks/results/meta_grad_cost.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from _common import command_line, machine, print_table, write_json  # noqa: E402
from tables import fn, opening, section, table  # noqa: E402


def time_calls(fn, min_time: float, min_repeats: int = 3, max_repeats: int = 30) -> tuple[float, float, int]:
    """(first call s, median of the following calls s, their count)."""
    import statistics

    t = time.perf_counter()
    fn()
    first = time.perf_counter() - t
    times = []
    while len(times) < max_repeats and (len(times) < min_repeats or sum(times) < min_time):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return first, statistics.median(times), len(times)


def tasks_for(rng, t: int, s: int, q: int, size: int, dim: int) -> dict:
    import numpy as np

    part = lambda n: {"images": rng.integers(0, 256, (t, n, size, size, 3), dtype=np.uint8),  # noqa: E731
                      "target": rng.normal(0, 0.3, (t, n, dim)).astype(np.float32)}
    return {"support": part(s), "query": part(q)}


def preset_rows(name: str, args) -> list[dict]:
    import jax
    import numpy as np
    import optax

    from mjx_visuomotor import presets
    from mjx_visuomotor.learn import meta, policy

    tcfg, mcfg = presets.baseline(name), presets.meta_train(name).meta
    pcfg, size = tcfg.policy, tcfg.image_size
    ecfg = pcfg.encoder_config(meta.ADAPTED)
    params = policy.init(jax.random.PRNGKey(0), pcfg, size)
    theta, frozen = meta.split_encoder(params)
    frozen = {**frozen, "feature_scale": np.ones(ecfg.feature_dim, np.float32)}
    loss_fn = meta.view_loss(pcfg)
    rng = np.random.default_rng(0)
    t, s, q, k = mcfg.meta_batch, mcfg.support, mcfg.query, mcfg.inner_steps
    tasks = tasks_for(rng, t, s, q, size, ecfg.feature_dim)
    flat = {key: np.concatenate([tasks["support"][key].reshape(-1, *tasks["support"][key].shape[2:]),
                                 tasks["query"][key].reshape(-1, *tasks["query"][key].shape[2:])])
            for key in ("images", "target")}
    common = {"preset": name, "width": ecfg.width, "head": ecfg.head, "image": size, "K": k, "tasks": t,
              "support": s, "query": q, "images": t * (s + q)}
    rows = []

    adam = optax.adam(1e-3)

    @jax.jit
    def plain(theta, opt_state, frozen, batch):
        value, grads = jax.value_and_grad(loss_fn)(theta, frozen, batch)
        updates, opt_state = adam.update(grads, opt_state, theta)
        return optax.apply_updates(theta, updates), opt_state, value

    state = {"theta": theta, "opt": adam.init(theta)}

    def one_plain():
        state["theta"], state["opt"], v = plain(state["theta"], state["opt"], frozen, flat)
        v.block_until_ready()

    first, med, n = time_calls(one_plain, args.min_time)
    base = med
    rows.append({**common, "variant": "plain fwd+bwd", "compile_s": first - med, "step_ms": 1000 * med, "n": n,
                 "ratio": 1.0})

    variants = [("first-order", {"first_order": True}), ("second-order", {}), ("second-order remat", {"remat": True})]
    if args.vmap:
        variants.append(("second-order vmap", {"task_groups": None}))
    for label, kw in variants:
        mc = dataclasses.replace(mcfg, first_order=kw.get("first_order", False))
        opt = meta.make_meta_optimizer(mc)
        step = meta.make_meta_step(loss_fn, opt, kw.get("first_order", False), False, kw.get("remat", False),
                                   kw.get("task_groups", 1))
        mp = jax.tree.map(lambda x: jax.numpy.array(x, copy=True), meta.init_meta_params(theta, mc))
        st = {"mp": mp, "opt": opt.init(mp)}

        def one():
            st["mp"], st["opt"], m = step(st["mp"], st["opt"], frozen, tasks)
            m["meta_loss"].block_until_ready()

        first, med, n = time_calls(one, args.min_time, max_repeats=10 if "vmap" in label else 30)
        rows.append({**common, "variant": label, "compile_s": first - med, "step_ms": 1000 * med, "n": n,
                     "ratio": med / base})
        print(f"  {name} {label}: {1000 * med:.0f} ms ({med / base:.2f}x plain), compile {first - med:.1f} s",
              flush=True)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--presets", nargs="+", default=["smoke", "cpu"], choices=["smoke", "cpu", "paper"])
    p.add_argument("--vmap", action="store_true", help="also time the vmapped-task variant (slow on a CPU)")
    p.add_argument("--min-time", type=float, default=3.0, help="seconds of warm calls per variant (at least 3)")
    p.add_argument("--out", type=pathlib.Path, default=None, help="JSON path (default: results/meta_grad_cost.json)")
    args = p.parse_args(argv)
    import mjx_visuomotor  # noqa: F401 - the package's XLA flags before JAX starts

    rows = []
    for name in args.presets:
        rows += preset_rows(name, args)
    print_table(rows, ["preset", "width", "image", "K", "tasks", "support", "query", "variant", "step_ms",
                       "ratio", "compile_s", "n"])
    second = [r for r in rows if r["variant"] == "second-order"]
    for r in second:
        verdict = "meets" if r["ratio"] <= 4 else "misses"
        print(f"{r['preset']}: second-order meta-step = {r['ratio']:.2f}x a forward+backward pass on the same "
              f"{r['images']} images ({verdict} the <= 4x target at K = {r['K']})")
    payload = {"machine": machine(), "rows": rows, "argv": command_line()}
    print(f"wrote {write_json('meta_grad_cost', payload, args.out)}")
    return 0


# --- its section of docs/results (benchmarks/results_doc.py lists the sections) --------------------
COMMAND = "uv run python benchmarks/meta_grad_cost.py --vmap"  # docs' Regenerate line


@section("meta_grad_cost.json")
def doc_section(d: dict, results: pathlib.Path) -> list[str]:
    """This script's section of docs/results, from its file d (results_doc.PAGES places it)."""
    argv = d.get("argv")
    cmd = ("uv run python benchmarks/meta_grad_cost.py " + " ".join(argv)) if argv else COMMAND
    L = opening("## Meta-gradient cost", ["meta_grad_cost.json"], cmd, d.get("machine"))
    L += ["", "One MAML meta-step against a plain forward + backward pass on the same images; ratio = step time / "
          "plain, in the same process; compile = first call.", ""]
    rows = [[r.get("preset"), r.get("width"), r.get("head"), r.get("image"), r.get("K"), r.get("tasks"),
             f"{r.get('support')} + {r.get('query')}", r.get("images"), r.get("variant"), fn(r.get("compile_s")),
             fn(r.get("step_ms")), fn(r.get("ratio")), r.get("n")] for r in d.get("rows", [])]
    L += [table(["preset", "width", "head", "px", "K", "tasks", "support + query", "images", "variant", "compile s",
                 "step ms", "ratio", "repeats"], rows), ""]
    return L


if __name__ == "__main__":
    sys.exit(main())

"""The trade-off knob: which omega' / alpha_hat / add-on offset rule keeps the task.

For one prior and add-on, trains residual Q-learning under each rule at several multiples of
the auto omega' and several seeds (``rqcli.customization.customize``, the library path of
``rq customize``) and records, on the same evaluation episodes, what the customization's
"kept the task?" check measures: success and basic return, deterministic and sampled, of the
prior and of the customized policy, plus the add-on per step. Rules:

- ``today``:  omega' = m x auto, alpha_hat = residual.yml's (1 on CartPole), no offset
- ``tied``:   alpha_hat = omega' (a zero add-on is the prior exactly), no offset
- ``tied+offset``: alpha_hat = omega' and r_R + c, c from how episodes end
  (``rqcli.omega.termination_offset``)
- ``table4`` / ``table4+offset``: the task's residual.yml omega' and alpha_hat (appendix
  Table 4: the paper's settings for soft priors), without / with the offset
- ``default``: nothing given, what ``rq customize`` picks for this prior (the multiple is ignored)

Every finished unit is appended to ``--json`` (a rerun skips it); ``--md`` gets the table.

    .venv/bin/python benchmarks/knob.py --prior benchmarks/runs/priors/cartpole-ppo \\
        --addon rewards/cartpole_right.yaml --task cartpole --name ppo-cartpole-right \\
        --rules tied+offset:0.3,1,3,10 --rules tied:1,10 --rules today:1 --seeds 0,1
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import warnings
from pathlib import Path

import yaml

from rqcli.io_utils import atomic_write_json, atomic_write_text

RULES = {
    # the task's residual.yml entry (appendix Table 4), without / with the offset; the
    # multiple is ignored (omega' is the table's)
    "table4": {"alpha_hat": None, "addon_offset": 0.0, "omega_prime": None},
    "table4+offset": {"alpha_hat": None, "addon_offset": "auto", "omega_prime": None},
    "today": {"alpha_hat": None, "addon_offset": 0.0},
    "tied": {"alpha_hat": "omega", "addon_offset": 0.0},
    "tied+offset": {"alpha_hat": "omega", "addon_offset": "auto"},
}
# rq customize's default (nothing given: omega.default_knob picks the rule for this prior) is
# table4+offset's spec; the name says which question a run answers
RULES["default"] = RULES["table4+offset"]


def run_unit(args, rule: str, mult: float, seed: int, auto_w: float) -> dict:
    from rqcli.customization import customize

    spec = RULES[rule]
    out = Path(args.runs) / f"{rule}_{mult:g}x_s{seed}"
    t0 = time.time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = customize(
            args.prior,
            args.addon,
            task=args.task,
            omega_prime=spec.get("omega_prime", mult * auto_w),
            alpha_hat=spec["alpha_hat"],
            timesteps=args.timesteps,
            seed=seed,
            out=out,
            eval_episodes=args.episodes,
            progress=False,
            hp={"addon_offset": spec["addon_offset"]},
        )
    m = result.metrics
    ev = m["eval"]
    kept = m["kept_task"]
    cfg = m.get("prior_scale", {})
    return {
        "rule": rule,
        "mult": mult,
        "seed": seed,
        "omega_prime": cfg.get("omega_prime", mult * auto_w),
        "alpha_hat": spec["alpha_hat"] or "residual.yml",
        "addon_offset": yaml.safe_load((out / "config.yaml").read_text())["hyperparams"][
            "addon_offset"
        ],
        "addon_per_step": ev["addon_return"]["mean"] / ev["length"]["mean"],
        "deterministic": kept["deterministic"],
        "stochastic": kept["stochastic"],
        "prior_scale": cfg,
        "wall_s": round(time.time() - t0, 1),
    }


def prior_row(args) -> dict:
    from rqcli.evaluation import evaluate

    ev = evaluate(args.prior, args.task, addon=args.addon, episodes=args.episodes)["summary"]
    return {"addon_per_step": ev["addon_return"]["mean"] / ev["length"]["mean"]}


def table(records: list[dict], prior: dict) -> str:
    lines = [
        "| rule | omega' (x auto) | seeds | det. success | det. basic | add-on per step (change) "
        "| stoch. success | stoch. basic |",
        "|---|---|---|---|---|---|---|---|",
    ]
    first = records[0]
    p_det, p_sto = first["deterministic"]["prior"], first["stochastic"]["prior"]
    lines.append(
        f"| prior | - | - | {100 * p_det['success']:.0f}% | {p_det['basic_return']:.1f} | "
        f"{prior['addon_per_step']:.4f} | {100 * p_sto['success']:.0f}% | "
        f"{p_sto['basic_return']:.1f} |"
    )
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        groups.setdefault((r["rule"], r["mult"]), []).append(r)

    def span(values, fmt, scale=1.0):
        values = [scale * v for v in values]
        mean = statistics.fmean(values)
        if len(values) == 1:
            return fmt.format(mean)
        return f"{fmt.format(mean)} [{fmt.format(min(values))}, {fmt.format(max(values))}]"

    for (rule, mult), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1])):
        per_step = [r["addon_per_step"] for r in rs]
        change = (statistics.fmean(per_step) - prior["addon_per_step"]) / abs(
            prior["addon_per_step"]
        )
        lines.append(
            f"| {rule} | {rs[0]['omega_prime']:.4g} ({mult:g}x) | {len(rs)} | "
            f"{span([r['deterministic']['customized']['success'] for r in rs], '{:.0f}%', 100)} | "
            f"{span([r['deterministic']['customized']['basic_return'] for r in rs], '{:.1f}')} | "
            f"{span(per_step, '{:.4f}')} ({100 * change:+.0f}%) | "
            f"{span([r['stochastic']['customized']['success'] for r in rs], '{:.0f}%', 100)} | "
            f"{span([r['stochastic']['customized']['basic_return'] for r in rs], '{:.1f}')} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--prior", required=True)
    ap.add_argument("--addon", required=True)
    ap.add_argument("--task", required=True)
    ap.add_argument("--name", required=True)
    ap.add_argument("--rules", action="append", required=True, help="rule:m1,m2,...")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--timesteps", type=int, default=50_000)
    ap.add_argument("--episodes", type=int, default=50)
    args = ap.parse_args()
    args.runs = f"benchmarks/runs/knob/{args.name}"
    res = Path("benchmarks/results")
    json_path = res / f"knob-{args.name}.json"
    data = json.loads(json_path.read_text()) if json_path.exists() else {"units": []}
    from rqcli.addons import load_addon
    from rqcli.omega import resolve_omega_prime
    from rqcli.serialization import load_prior
    from rqcli.sources import resolve_source
    from rqcli.tasks import get_task

    task = get_task(args.task)
    prior_zip = resolve_source(args.prior).zip
    auto_w = resolve_omega_prime(
        "auto", load_prior(prior_zip, task), task, load_addon(args.addon, task), 1.0
    ).omega_prime
    data.update(
        prior=str(args.prior),
        addon=args.addon,
        task=args.task,
        timesteps=args.timesteps,
        episodes=args.episodes,
        auto_omega_prime=auto_w,
    )
    if "prior_row" not in data:
        data["prior_row"] = prior_row(args)
    done = {(u["rule"], u["mult"], u["seed"]) for u in data["units"]}
    seeds = [int(s) for s in args.seeds.split(",")]
    for spec in args.rules:
        rule, mults = spec.split(":")
        for mult in [float(m) for m in mults.split(",")]:
            for seed in seeds:
                if (rule, mult, seed) in done:
                    continue
                rec = run_unit(args, rule, mult, seed, auto_w)
                data["units"].append(rec)
                atomic_write_json(json_path, data)
                print(
                    f"{rule} {mult:g}x seed {seed}: det {rec['deterministic']['customized']} "
                    f"stoch {rec['stochastic']['customized']} add-on/step "
                    f"{rec['addon_per_step']:.4f} ({rec['wall_s']} s)",
                    flush=True,
                )
    md = [
        f"# The trade-off knob: {args.name}",
        "",
        f"Command: `.venv/bin/python benchmarks/knob.py --prior {args.prior} --addon {args.addon} "
        f"--task {args.task} --name {args.name} "
        + " ".join(f"--rules {r}" for r in args.rules)
        + f" --seeds {args.seeds} --timesteps {args.timesteps} --episodes {args.episodes}`",
        "",
        f"Residual Q-learning, {args.timesteps} env steps per run; auto omega' = {auto_w:.4g}; "
        f"{args.episodes} evaluation episodes (seeded 1000000 + i), the same for the prior and "
        "every run, deterministic and sampled. Mean over seeds [min, max].",
        "",
        table(data["units"], data["prior_row"]),
        "",
    ]
    atomic_write_text(res / f"knob-{args.name}.md", "\n".join(md))
    print("\n".join(md))


if __name__ == "__main__":
    main()

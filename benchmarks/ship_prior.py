"""Ship a trained prior: the run's best evaluated model into ``priors/<task>/<algo>.zip`` with a
card ``priors/<task>/<algo>.json`` (budget, wall time, periodic evaluations, and a 200-episode
evaluation on the episodes ``rq eval`` uses).

    .venv/bin/python benchmarks/ship_prior.py RUN_DIR [--episodes 200] [--note TEXT] [--dry-run]

A run started with ``rq train-prior --init-from`` a shipped prior continues that prior's card:
its steps and periodic evaluations are counted from the source's steps, the source card's
evaluations and wall time are carried over. ``--dry-run`` evaluates and prints, writes nothing.

The zip is the run's ``best_model.zip`` (the best periodic evaluation) when there is one, else
its ``model.zip`` (``--model final``: always ``model.zip``); it is loaded back through rq's
safe path before it is written, and shipped
without its optimizers' running state (:func:`strip_optimizer_state`: about half the bytes).
``--strip ZIP [ZIP ...]`` does only that to zips already shipped. The card's ``zip_steps`` is
the steps the zip itself trained (a best checkpoint is earlier than the run's end,
``trained_steps_at_least``); ``--zip-steps`` fills it in every shipped card from its zip.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
import torch
import yaml
from common import RESULTS, ROOT, load_json

from priors import write_markdown
from rqcli.evaluation import EVAL_SEED, evaluate
from rqcli.io_utils import atomic_write_json
from rqcli.serialization import file_hash, load_model
from rqcli.tasks import get_task
from rqcli.zipdata import read_zip_data

PRIORS = ROOT.parent / "priors"


def strip_optimizer_state(path: Path) -> tuple[int, int]:
    """Rewrite the zip at ``path`` with every ``*optimizer.pth`` entry's ``state`` (Adam's
    moments, as large as the weights twice over) emptied; ``param_groups`` stay, so SB3's own
    ``load`` and rq's safe loader read it unchanged, and every other entry is copied byte for
    byte. Read with ``torch.load(weights_only=True)`` (no pickle runs), replaced atomically.
    Returns (bytes before, bytes after)."""
    path = Path(path)
    before = path.stat().st_size
    with zipfile.ZipFile(path) as src:
        entries = [(info, src.read(info.filename)) for info in src.infolist()]
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".zip.tmp")
    os.close(fd)
    try:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as dst:
            for info, raw in entries:
                if info.filename.endswith("optimizer.pth"):
                    state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
                    buf = io.BytesIO()
                    torch.save({"state": {}, "param_groups": state["param_groups"]}, buf)
                    raw = buf.getvalue()
                dst.writestr(info, raw)
        os.chmod(tmp, 0o644)  # mkstemp makes it 0600; a shipped zip is for everyone to read
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return before, path.stat().st_size


def zip_steps(path: Path, init_from: dict | None) -> int | None:
    """The steps the zip itself trained, counted from an ``--init-from`` source's steps (a best
    checkpoint is earlier than its run's end); read from the zip's JSON data, never a pickle."""
    done = read_zip_data(path).get("num_timesteps")
    offset = int((init_from or {}).get("source_timesteps", 0))
    return offset + int(done) if done is not None else None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path, nargs="?")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--note", default="")
    ap.add_argument("--strip", type=Path, nargs="+", metavar="ZIP")
    ap.add_argument("--dry-run", action="store_true", help="evaluate and print; write nothing")
    ap.add_argument(
        "--model",
        choices=("best", "final"),
        default="best",
        help="best: the run's best_model.zip where there is one; final: its model.zip "
        "(for a run whose last model evaluates better than its best periodic checkpoint)",
    )
    ap.add_argument(
        "--zip-steps",
        action="store_true",
        help="fill every shipped card's zip_steps from its zip (no evaluation) and rewrite priors.md",
    )
    args = ap.parse_args()
    if args.zip_steps:
        for card_path in sorted(PRIORS.glob("*/*.json")):
            card = load_json(card_path, {})
            card["zip_steps"] = zip_steps(card_path.with_suffix(".zip"), card.get("init_from"))
            atomic_write_json(card_path, card)
            print(f"{card_path}: zip_steps {card['zip_steps']}")
        write_markdown(load_json(RESULTS / "priors.json", {}))
        return
    if args.strip:
        for path in args.strip:
            b, a = strip_optimizer_state(path)
            print(f"{path}: {b / 1e6:.2f} MB -> {a / 1e6:.2f} MB")
        return
    if args.run is None:
        ap.error("give RUN_DIR (or --strip ZIP ...)")
    run = args.run
    config = yaml.safe_load((run / "config.yaml").read_text())
    task, algo = get_task(config["task"]), config["algo"]
    best = run / "best_model.zip"
    source = best if args.model == "best" and best.exists() else run / "model.zip"
    model = load_model(source, task)  # the safe path: refuses anything it cannot read as data
    init = config.get("init_from") or {}
    offset = int(init.get("source_timesteps", 0))  # --init-from: steps the source had trained
    earlier = _source_card(init)
    evals = dict(earlier.get("periodic_evaluations", {}))
    npz = run / "eval" / "evaluations.npz"
    if npz.exists():
        with np.load(npz, allow_pickle=False) as d:
            evals |= {
                str(offset + int(t)): round(float(r.mean()), 2)
                for t, r in zip(d["timesteps"], d["results"], strict=True)
            }
    t0 = time.time()
    summary = evaluate(model, task, addon=task.default_addon_path, episodes=args.episodes)[
        "summary"
    ]
    metric = task.metrics[0].name
    if args.dry_run:
        print(json.dumps({"zip": str(source), **_brief(summary, metric)}, indent=2))
        return
    out_dir = PRIORS / task.name
    out_dir.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(source, out_dir / f"{algo}.zip")
    strip_optimizer_state(out_dir / f"{algo}.zip")
    card = {
        "task": task.name,
        "env_id": task.env_id,
        "algo": algo,
        "seed": config.get("seed"),
        "command": (run / "command.txt").read_text().strip()
        if (run / "command.txt").exists()
        else None,
        "planned_steps": offset + int(config.get("timesteps") or 0),
        "init_from": init or None,
        "trained_steps_at_least": max((int(k) for k in evals), default=None)
        if source.name == "best_model.zip"
        else offset + int(config.get("timesteps") or 0),
        "zip_steps": zip_steps(source, init),
        "sha256": file_hash(out_dir / f"{algo}.zip"),
        "this_zip": f"{source.name} of the run"
        + (" (the best periodic evaluation)" if source.name == "best_model.zip" else ""),
        "periodic_evaluations": evals,
        # a finished run's metrics, else (stopped by hand) its checkpoint's record
        "train_wall_time_s": (earlier.get("train_wall_time_s") or 0)
        + (
            load_json(run / "metrics.json", {}).get("train_wall_time_s")
            or load_json(run / "checkpoints" / "state.json", {}).get("train_wall_time_s")
            or 0
        ),
        "note": args.note,
        "evaluation": {
            "episodes": args.episodes,
            "seeds": f"{EVAL_SEED} + i, deterministic",
            "success_rate": summary.get("success_rate"),
            "basic_return": [summary["basic_return"]["mean"], summary["basic_return"]["std"]],
            "addon_return": [summary["addon_return"]["mean"], summary["addon_return"]["std"]],
            metric: [summary[metric]["mean"], summary[metric]["std"]],
            "wall_time_s": round(time.time() - t0, 1),
        },
    }
    atomic_write_json(out_dir / f"{algo}.json", card)
    print(json.dumps(card["evaluation"], indent=2))
    write_markdown(load_json(RESULTS / "priors.json", {}))  # priors.md lists the shipped zips


def _source_card(init: dict) -> dict:
    """The card shipped beside an ``--init-from`` source zip, if it is the one it describes."""
    if not init:
        return {}
    card = load_json(Path(init["path"]).with_suffix(".json"), {})
    if card and card.get("sha256") not in (None, init.get("sha256")):
        return {}
    return card


def _brief(summary: dict, metric: str) -> dict:
    return {
        "success_rate": summary.get("success_rate"),
        "basic_return": [summary["basic_return"]["mean"], summary["basic_return"]["std"]],
        metric: [summary[metric]["mean"], summary[metric]["std"]],
    }


if __name__ == "__main__":
    main()

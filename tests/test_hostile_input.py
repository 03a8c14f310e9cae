"""The hostile-input corpus, round two: data files that try to run code, outputs that would
replace a user's files, inputs that hang or exhaust memory, records of the wrong types.

Every case is refused as the bad-input corpus requires (tests/test_bad_input.py): exit 2, one
``error: ...`` line on stderr, nothing on stdout, no traceback, the workspace unchanged, within
60 s. Every payload here, if it ever ran, would create the file ``PWNED`` in the workspace:
each case also checks that it does not exist.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import signal
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from fixtures import assert_refused, corpus_workspace, save, snapshot, soft_dqn_model

MARKER = "PWNED"


class _Payload:
    """Pickled, it creates the marker file when unpickled (an attacker's pickle)."""

    def __init__(self, path: str):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def _laughs(levels: int = 9) -> str:
    """YAML anchors that expand to 9**levels strings ("billion laughs"), in ~300 bytes."""
    lines = ['l0: &l0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, levels):
        lines.append(f"l{i}: &l{i} [" + ",".join([f"*l{i - 1}"] * 9) + "]")
    return "\n".join(lines) + "\n"


def _edit_run(src: Path, dst: Path, **changes) -> Path:
    shutil.copytree(src, dst)
    cfg = yaml.safe_load((dst / "config.yaml").read_text())
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(cfg.get(key), dict):
            cfg[key] = {**cfg[key], **value}
        else:
            cfg[key] = value
    (dst / "config.yaml").write_text(yaml.safe_dump(cfg))
    return dst


def _edit_zip(src: Path, dst: Path, data_edit=None, extra: dict | None = None, raw=None) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            if extra and item.filename in extra:
                continue
            content = zin.read(item.filename)
            if item.filename == "data" and (data_edit or raw is not None):
                content = raw if raw is not None else json.dumps(data_edit(json.loads(content)))
            zout.writestr(item.filename, content)
        for name, content in (extra or {}).items():
            zout.writestr(name, content)
    return dst


def _zoo_dir(ws: Path, name: str, args: str, config: str = "", zip_src: Path | None = None):
    """An rl_zoo3-layout run: NAME/CartPole-v1.zip and NAME/CartPole-v1/{args,config}.yml."""
    run = ws / name
    (run / "CartPole-v1").mkdir(parents=True)
    shutil.copy(zip_src or ws / "prior.zip", run / "CartPole-v1.zip")
    (run / "CartPole-v1" / "args.yml").write_text(args)
    if config:
        (run / "CartPole-v1" / "config.yml").write_text(config)
    return run


def _vecnormalize(path: Path, obs_rms: dict, **attrs) -> Path:
    """A vecnormalize.pkl saved by SB3's own VecNormalize, its statistics set to ``obs_rms``."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from rqcli.tasks import CARTPOLE

    venv = VecNormalize(DummyVecEnv([CARTPOLE.make]), norm_reward=False)
    venv.obs_rms.mean = np.asarray(obs_rms["mean"])  # an object array stays one
    venv.obs_rms.var = np.asarray(obs_rms["var"], dtype=np.float64)
    for key, value in attrs.items():
        setattr(venv, key, value)
    venv.save(str(path))
    return path


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    ws = corpus_workspace(tmp_path_factory.mktemp("hostile"))
    marker = str(ws / MARKER)
    # ---- code run from data ----
    (ws / "evil.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    np.savez(ws / "evil.npz", obs=np.array([_Payload(marker)], dtype=object), acts=np.zeros(1))
    np.savez(
        ws / "objinfos.npz",
        obs=np.zeros((3, 4)),
        acts=np.zeros(2),
        indices=np.zeros(0, int),
        terminal=np.array([True]),
        rews=np.zeros(2),
        infos=np.array([_Payload(marker)], dtype=object),
    )
    (ws / "evil.py").write_text(
        f"open({marker!r}, 'w').close()\ndef addon_reward(*a):\n    return 0.0\n"
    )
    _edit_run(ws / "run", ws / "run_pyaddon", addon=str(ws / "evil.py"))
    for name, spec in (("abort", "os:abort"), ("mkdtemp", "tempfile:mkdtemp"), ("this", "this:s")):
        _edit_run(ws / "run", ws / f"run_task_{name}", task=spec)
        _zoo_dir(ws, f"zoo_{name}", f"env: '{spec}'\nalgo: dqn\n")
        (ws / f"addon_task_{name}.yaml").write_text(f"task: '{spec}'\nexpression: '0'\n")
    _zoo_dir(ws, "zoo_env_list", "env: [1, 2]\nalgo: dqn\n")
    _zoo_dir(ws, "zoo_python_tag", "!!python/object/apply:os.system ['touch PWNED']\n")
    _zoo_dir(ws, "zoo_laughs_args", _laughs() + "env: CartPole-v1\n")
    _zoo_dir(ws, "zoo_laughs_config", "env: CartPole-v1\nalgo: dqn\n", _laughs())
    _zoo_dir(ws, "zoo_malformed", "env: [unclosed\n")
    # ---- hangs: FIFOs, billion laughs, huge numbers ----
    os.mkfifo(ws / "fifo.yaml")
    os.mkfifo(ws / "fifo.zip")
    os.mkfifo(ws / "fifo.py")
    os.mkfifo(ws / "fifo.npz")
    (ws / "laughs.yaml").write_text(_laughs())
    (ws / "addon_laughs_name.yaml").write_text(
        _laughs() + "task: cartpole\nname: *l8\nexpression: '0'\n"
    )
    (ws / "addon_laughs_desc.yaml").write_text(
        _laughs() + "task: cartpole\ndescription: *l8\nexpression: '0'\n"
    )
    _edit_run(ws / "run", ws / "run_laughs")
    (ws / "run_laughs" / "config.yaml").write_text(
        _laughs() + (ws / "run" / "config.yaml").read_text()
    )
    run_ckpt = ws / "run_ckpt"
    shutil.copytree(ws / "run", run_ckpt)
    (run_ckpt / "model.zip").unlink()
    (run_ckpt / "checkpoints").mkdir(exist_ok=True)
    shutil.copy(ws / "prior.zip", run_ckpt / "checkpoints" / "model.zip")
    for name, state in (
        ("fifo", None),
        ("invalid", "{not json"),
        ("list", "[1, 2]"),
        ("deep", "[" * 100_000 + "]" * 100_000),
    ):
        d = ws / f"run_state_{name}"
        shutil.copytree(run_ckpt, d)
        sf = d / "checkpoints" / "state.json"
        sf.unlink(missing_ok=True)
        os.mkfifo(sf) if state is None else sf.write_text(state)
    for name, lock in (
        ("fifo", None),
        ("garbage", "\x00\x01garbage"),
        ("list", "[1]"),
        ("badpid", '{"pid": "abc", "host": 5, "started": "x"}'),
    ):
        d = ws / f"lock_{name}"
        d.mkdir()
        (os.mkfifo(d / ".rq.lock") if lock is None else (d / ".rq.lock").write_text(lock))
    (ws / "loop_a").symlink_to(ws / "loop_b")
    (ws / "loop_b").symlink_to(ws / "loop_a")
    (ws / "dangling").symlink_to(ws / "nowhere" / "x")
    (ws / "config_dir").mkdir()
    (ws / "binary.yaml").write_bytes(b"\x00\x01\x02\xff\xfe" * 50)
    (ws / "binary.py").write_bytes(b"\x00\x01\x02\xff\xfe" * 50)
    (ws / "latin1.yaml").write_bytes(b"task: cartpole\nexpression: '0' # \xe9\xe9\n")
    (ws / "big.yaml").write_bytes(b"# " + b"x" * (5 * 1024 * 1024) + b"\n")
    # ---- Python add-ons that misbehave ----
    bodies = {
        "loop": "    while True:\n        pass\n",
        "sleep": "    import time\n    time.sleep(3600)\n",
        "huge_int": "    return 10**400\n",
        "fraction": "    from fractions import Fraction\n    return Fraction(10**400, 3)\n",
        "bad_array": "    class A:\n        def __array__(self, *a, **k):\n            raise RuntimeError('no')\n    return A()\n",
        "base_exc": "    class E(BaseException):\n        pass\n    raise E('boom')\n",
        "os_exit": "    import os\n    os._exit(0)\n",
        "sys_exit": "    raise SystemExit(0)\n",
        "nan": "    return float('nan')\n",
        "text": "    return '1.0'\n",
        "none": "    return None\n",
        "vector": "    return [1.0, 2.0]\n",
    }
    for name, body in bodies.items():
        (ws / f"py_{name}.py").write_text(
            f"TASK = 'cartpole'\ndef addon_reward(obs, action, next_obs, info):\n{body}"
        )
    (ws / "py_import_exit.py").write_text("import os\nos._exit(0)\n")
    (ws / "py_import_loop.py").write_text("while True:\n    pass\n")
    (ws / "py_import_base.py").write_text("raise BaseException('at import')\n")
    # ---- model zips with bad contents ----
    prior = ws / "prior.zip"
    _edit_zip(prior, ws / "deep.zip", raw=("[" * 100_000 + "]" * 100_000).encode())
    _edit_zip(prior, ws / "gamma_nan.zip", lambda d: {**d, "gamma": float("nan")})
    _edit_zip(prior, ws / "gamma_5.zip", lambda d: {**d, "gamma": 5})
    _edit_zip(prior, ws / "freq_bad.zip", lambda d: {**d, "rq_train_freq": "every tuesday"})
    _edit_zip(prior, ws / "freq_list.zip", lambda d: {**d, "rq_train_freq": [0, "step"]})
    _edit_zip(
        prior,
        ws / "lr_text.zip",
        lambda d: {
            **d,
            "learning_rate": {":type:": "<class 'function'>", ":serialized:": "AAAA"},
            "rq_schedules": {"learning_rate": "lin_abc"},
        },
    )
    _edit_zip(
        prior,
        ws / "evil_act.zip",
        lambda d: {
            **d,
            "policy_kwargs": {
                "activation_fn": {
                    ":type:": "<class 'type'>",
                    ":serialized:": "",
                    "__module__": "evil.module",
                    "__name__": "ReLU",
                }
            },
        },
    )
    with zipfile.ZipFile(prior) as z:
        policy = z.read("policy.pth")
    import io

    import torch

    state = torch.load(io.BytesIO(policy), weights_only=True)
    for name, value in (("nan", float("nan")), ("inf", float("inf"))):
        bad = {
            k: (v.clone().fill_(value) if v.is_floating_point() else v) for k, v in state.items()
        }
        buf = io.BytesIO()
        torch.save(bad, buf)
        _edit_zip(prior, ws / f"weights_{name}.zip", extra={"policy.pth": buf.getvalue()})
    # a zip member that would decompress to 1 GiB (the 'pytorch_variables.pth' slot)
    big = ws / "bomb.zip"
    shutil.copy(prior, big)
    with zipfile.ZipFile(big, "a", zipfile.ZIP_DEFLATED) as z:
        with z.open("bomb.bin", "w", force_zip64=True) as member:
            chunk = b"\x00" * (1 << 24)
            for _ in range(64):
                member.write(chunk)
    # customized-zip carriers with a bad rq_prior.json
    blob = prior.read_bytes()
    sha = hashlib.sha256(blob).hexdigest()
    metas = {
        "invalid": b"{not json",
        "list": b"[1, 2]",
        "no_algo": json.dumps({"sha256": sha}).encode(),
        "norm_text": json.dumps({"algo": "soft-dqn", "sha256": sha, "obs_norm": "mean=0"}).encode(),
        "sac_in_dqn": json.dumps({"algo": "sac", "sha256": sha}).encode(),
        "temp_nan": json.dumps({"algo": "soft-dqn", "sha256": sha, "temperature": "nan"}).encode(),
    }
    for name, meta in metas.items():
        _edit_zip(
            prior,
            ws / f"carrier_{name}.zip",
            lambda d: {**d, "rq_algo": "residual-dqn"},
            extra={"rq_prior.zip": blob, "rq_prior.json": meta},
        )
    sac_blob = (ws / "sac.zip").read_bytes()
    _edit_zip(
        prior,
        ws / "carrier_sac_blob.zip",
        lambda d: {**d, "rq_algo": "residual-dqn"},
        extra={
            "rq_prior.zip": sac_blob,
            "rq_prior.json": json.dumps(
                {"algo": "sac", "sha256": hashlib.sha256(sac_blob).hexdigest()}
            ).encode(),
        },
    )
    # vecnormalize.pkl beside a zip, malformed in the ways a file can be
    mean, var = [0.0] * 4, [1.0] * 4
    vn_cases = {
        "shape": dict(obs_rms={"mean": [0.0] * 3, "var": [1.0] * 3, "count": 1.0}),
        "nan_mean": dict(obs_rms={"mean": [float("nan")] * 4, "var": var, "count": 1.0}),
        "neg_var": dict(obs_rms={"mean": mean, "var": [-1.0] * 4, "count": 1.0}),
        "text_clip": dict(obs_rms={"mean": mean, "var": var, "count": 1.0}, clip_obs="ten"),
        "object": dict(obs_rms={"mean": np.array([{"a": 1}] * 4, dtype=object), "var": var}),
        "payload": None,
    }
    for name, spec in vn_cases.items():
        d = ws / f"vn_{name}"
        d.mkdir()
        shutil.copy(prior, d / "model.zip")
        if spec is None:
            (d / "vecnormalize.pkl").write_bytes(pickle.dumps(_Payload(marker)))
        else:
            _vecnormalize(d / "vecnormalize.pkl", **spec)
    # ---- run records of the wrong types (resume) ----
    wrong = {
        "seed_text": {"seed": "abc"},
        "seed_huge": {"seed": 10**30},
        "timesteps_text": {"timesteps": "many"},
        "timesteps_neg": {"timesteps": -5},
        "omega_text": {"omega": "big"},
        "omega_nan": {"omega": float("nan")},
        "offset_text": {"hyperparams": {"addon_offset": "lots"}},
        "n_envs_huge": {"hyperparams": {"n_envs": 100000000}},
        "n_envs_float": {"hyperparams": {"n_envs": 1e8}},
        "hp_list": {"hyperparams": [1, 2]},
        "task_list": {"task": [1, 2]},
        "algo_none": {"algo": None},
        "channel_bad": {"channel": "everything"},
        "ckpt_every_text": {"checkpoint_every": "often"},
    }
    for name, change in wrong.items():
        _edit_run(run_ckpt, ws / f"resume_{name}", **change)
    # replay buffer with pos > size
    (ws / "plain.txt").write_text("a plain file\n")
    (ws / "keep").mkdir()
    (ws / "keep" / "notes.txt").write_text("the user's notes\n")
    return ws


CP = "rewards/cartpole_center.yaml"
A = "--addon"
C = ["--task", "cartpole"]
T10 = ["--timesteps", "10"]
HP = ["train-prior", *T10, "--hp"]
CUST = ["customize", "prior.zip", A, CP]
LAUGHS_HP = "x=" + _laughs().replace("\n", "\n")  # a YAML value with the anchors

CASES: list[tuple[str, list[str]]] = [
    # ---- code run from data ----
    ("bc-demos-pickle", ["train-prior", "--method", "bc", *C, "--demos", "evil.pkl"]),
    (
        "gail-demos-pickle",
        ["train-prior", "--method", "gail", *C, "--gen-algo", "ppo", "--demos", "evil.pkl"],
    ),
    ("bc-demos-npz-object", ["train-prior", "--method", "bc", *C, "--demos", "evil.npz"]),
    (
        "gail-demos-npz-object",
        ["train-prior", "--method", "gail", *C, "--gen-algo", "ppo", "--demos", "evil.npz"],
    ),
    ("bc-demos-fifo", ["train-prior", "--method", "bc", *C, "--demos", "fifo.npz"]),
    ("bc-demos-text", ["train-prior", "--method", "bc", *C, "--demos", "plain.txt"]),
    ("bc-demos-dir-not-dataset", ["train-prior", "--method", "bc", *C, "--demos", "keep"]),
    ("eval-run-python-addon", ["eval", "run_pyaddon", "--episodes", "1"]),
    (
        "customize-resume-python-addon",
        ["customize", "run_pyaddon/model.zip", A, CP, "--resume", "run_pyaddon"],
    ),
    *[
        (f"eval-run-task-{n}", ["eval", f"run_task_{n}", "--episodes", "1"])
        for n in ("abort", "mkdtemp", "this")
    ],
    *[
        (f"eval-zoo-env-{n}", ["eval", f"zoo_{n}", "--episodes", "1"])
        for n in ("abort", "mkdtemp", "this")
    ],
    *[
        (f"customize-zoo-env-{n}", ["customize", f"zoo_{n}", A, CP])
        for n in ("abort", "mkdtemp", "this")
    ],
    *[
        (f"addon-check-task-{n}", ["addon", "check", f"addon_task_{n}.yaml"])
        for n in ("abort", "mkdtemp", "this")
    ],
    *[
        (f"customize-addon-task-{n}", ["customize", "prior.zip", A, f"addon_task_{n}.yaml"])
        for n in ("abort", "mkdtemp", "this")
    ],
    *[
        (f"plan-addon-task-{n}", ["plan", "--prior", "prior.zip", A, f"addon_task_{n}.yaml"])
        for n in ("abort", "this")
    ],
    ("eval-zoo-env-list", ["eval", "zoo_env_list", "--episodes", "1"]),
    ("eval-zoo-python-tag", ["eval", "zoo_python_tag", "--episodes", "1"]),
    ("eval-zoo-malformed", ["eval", "zoo_malformed", "--episodes", "1"]),
    ("eval-vecnormalize-payload", ["eval", "vn_payload/model.zip", *C, "--episodes", "1"]),
    ("eval-config-python-addon-resume", ["train-prior", "--resume", "run_pyaddon"]),
    # ---- outputs that would replace a user's files ----
    ("demos-out-run", ["demos", "prior.zip", *C, "--episodes", "1", "--out", "run"]),
    ("demos-out-cwd", ["demos", "prior.zip", *C, "--episodes", "1", "--out", "."]),
    ("demos-out-keep", ["demos", "prior.zip", *C, "--episodes", "1", "--out", "keep"]),
    ("demos-out-file", ["demos", "prior.zip", *C, "--episodes", "1", "--out", "plain.txt"]),
    ("eval-out-run", ["eval", "prior.zip", *C, "--episodes", "1", "--out", "run"]),
    ("eval-out-keep", ["eval", "prior.zip", *C, "--episodes", "1", "--out", "keep"]),
    ("eval-out-cwd", ["eval", "prior.zip", *C, "--episodes", "1", "--out", "."]),
    ("plan-out-run", ["plan", *C, "--prior", "prior.zip", "--episodes", "1", "--out", "run"]),
    ("plan-out-keep", ["plan", *C, "--prior", "prior.zip", "--episodes", "1", "--out", "keep"]),
    ("compare-out-run", ["compare", *C, "--prior", "prior.zip", "--out", "run"]),
    ("compare-out-keep", ["compare", *C, "--prior", "prior.zip", "--out", "keep"]),
    ("sweep-out-run", ["sweep", "prior.zip", *C, A, CP, "--out", "run"]),
    ("sweep-out-keep", ["sweep", "prior.zip", *C, A, CP, "--out", "keep"]),
    ("demo-out-run", ["demo", "--timesteps", "10", "--out", "run"]),
    ("demo-out-keep", ["demo", "--timesteps", "10", "--out", "keep"]),
    ("eval-out-dangling", ["eval", "prior.zip", *C, "--episodes", "1", "--out", "dangling"]),
    ("eval-out-loop", ["eval", "prior.zip", *C, "--episodes", "1", "--out", "loop_a"]),
    ("customize-out-dangling", [*CUST, "--out", "dangling"]),
    ("customize-out-loop", [*CUST, "--out", "loop_a"]),
    ("train-out-proc", ["train-prior", *T10, "--out", "/proc/rq-run"]),
    ("eval-out-proc", ["eval", "prior.zip", *C, "--episodes", "1", "--out", "/proc/rq-eval"]),
    # ---- hangs: FIFOs and other non-regular files ----
    ("config-fifo", ["train-prior", *T10, "--config", "fifo.yaml"]),
    ("customize-config-fifo", [*CUST, "--config", "fifo.yaml"]),
    ("addon-fifo", ["customize", "prior.zip", A, "fifo.yaml"]),
    ("addon-py-fifo", ["customize", "prior.zip", A, "fifo.py"]),
    ("addon-check-fifo", ["addon", "check", "fifo.yaml"]),
    ("model-fifo", ["eval", "fifo.zip", *C]),
    ("model-dev-null", ["eval", "/dev/null", *C]),
    ("model-dev-zero", ["eval", "/dev/zero", *C]),
    ("prior-fifo", ["customize", "fifo.zip", A, CP]),
    ("plan-prior-fifo", ["plan", *C, "--prior", "fifo.zip"]),
    ("resume-state-fifo", ["train-prior", "--resume", "run_state_fifo"]),
    ("resume-state-invalid", ["train-prior", "--resume", "run_state_invalid"]),
    ("resume-state-list", ["train-prior", "--resume", "run_state_list"]),
    ("resume-state-deep", ["train-prior", "--resume", "run_state_deep"]),
    *[(f"lock-{n}", [*CUST, "--out", f"lock_{n}"]) for n in ("fifo", "garbage", "list", "badpid")],
    *[(f"train-lock-{n}", ["train-prior", *T10, "--out", f"lock_{n}"]) for n in ("fifo", "badpid")],
    ("config-directory", ["train-prior", *T10, "--config", "config_dir"]),
    ("config-binary", ["train-prior", *T10, "--config", "binary.yaml"]),
    ("config-symlink-loop", ["train-prior", *T10, "--config", "loop_a"]),
    ("config-dangling", ["train-prior", *T10, "--config", "dangling"]),
    ("config-too-big", ["train-prior", *T10, "--config", "big.yaml"]),
    ("config-latin1", ["train-prior", *T10, "--config", "latin1.yaml"]),
    ("addon-binary-yaml", ["customize", "prior.zip", A, "binary.yaml"]),
    ("addon-binary-py", ["customize", "prior.zip", A, "binary.py"]),
    ("addon-too-big", ["customize", "prior.zip", A, "big.yaml"]),
    ("addon-symlink-loop", ["customize", "prior.zip", A, "loop_a"]),
    ("addon-check-binary", ["addon", "check", "binary.py"]),
    # ---- billion laughs ----
    ("config-laughs", ["train-prior", *T10, "--config", "laughs.yaml"]),
    ("customize-config-laughs", [*CUST, "--config", "laughs.yaml"]),
    ("addon-laughs-name", ["customize", "prior.zip", A, "addon_laughs_name.yaml"]),
    ("addon-laughs-description", ["customize", "prior.zip", A, "addon_laughs_desc.yaml"]),
    ("addon-check-laughs", ["addon", "check", "addon_laughs_name.yaml"]),
    (
        "hp-laughs",
        [
            "train-prior",
            *T10,
            "--hp",
            "policy_kwargs="
            + "{a: &a [1,1,1,1,1,1,1,1,1], b: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a], c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b], d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c], e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d], f: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e]}",
        ],
    ),
    ("run-config-laughs", ["eval", "run_laughs", "--episodes", "1"]),
    ("zoo-args-laughs", ["eval", "zoo_laughs_args", "--episodes", "1"]),
    ("zoo-config-laughs", ["eval", "zoo_laughs_config", "--episodes", "1"]),
    # ---- hyperparameters that hang, exhaust memory or crash later ----
    ("hp-gradient-steps-huge", [*HP, "gradient_steps=100000000"]),
    ("hp-gradient-steps-text", [*HP, "gradient_steps=abc"]),
    ("hp-gradient-steps-float", [*HP, "gradient_steps=1.5"]),
    ("hp-train-freq-zero", [*HP, "train_freq=0"]),
    ("hp-train-freq-text", [*HP, "train_freq=often"]),
    ("hp-train-freq-list", [*HP, "train_freq=[1, 'fortnight']"]),
    ("hp-train-freq-negative", [*HP, "train_freq=-3"]),
    ("hp-net-arch-negative", [*HP, "policy_kwargs=dict(net_arch=[-5])"]),
    ("hp-net-arch-huge", [*HP, "policy_kwargs=dict(net_arch=[1e6,1e6])"]),
    ("hp-net-arch-wide", [*HP, "policy_kwargs=dict(net_arch=[10000,10000,10000])"]),
    ("hp-net-arch-text", [*HP, "policy_kwargs=dict(net_arch='big')"]),
    ("hp-net-arch-zero", [*HP, "policy_kwargs=dict(net_arch=[0])"]),
    ("hp-buffer-huge", [*HP, "buffer_size=1e10"]),
    ("hp-batch-huge", [*HP, "batch_size=1e8"]),
    ("hp-private", [*HP, "_init_setup_model=false"]),
    ("hp-private-2", [*HP, "_last_obs=1"]),
    ("customize-hp-gradient-steps", [*CUST, "--hp", "gradient_steps=100000000"]),
    ("customize-hp-train-freq", [*CUST, "--hp", "train_freq=0"]),
    ("customize-hp-net-arch", [*CUST, "--hp", "policy_kwargs=dict(net_arch=[-5])"]),
    ("customize-hp-buffer", [*CUST, "--hp", "buffer_size=1e10"]),
    ("customize-hp-private", [*CUST, "--hp", "_init_setup_model=false"]),
    (
        "customize-warmstart-scale-nan",
        [
            "customize",
            "sac.zip",
            A,
            "rewards/mountaincar_no_negative.yaml",
            "--warmstart-scale",
            "nan",
        ],
    ),
    (
        "customize-warmstart-scale-zero",
        [
            "customize",
            "sac.zip",
            A,
            "rewards/mountaincar_no_negative.yaml",
            "--warmstart-scale",
            "0",
        ],
    ),
    ("customize-omega-subnormal", [*CUST, "--omega-prime", "1e-320"]),
    ("customize-alpha-subnormal", [*CUST, "--alpha-hat", "1e-320"]),
    ("train-extra-without-resume", ["train-prior", *T10, "--extra-timesteps", "5"]),
    ("customize-extra-without-resume", [*CUST, "--extra-timesteps", "5"]),
    (
        "trajectories-max-steps-zero",
        ["trajectories", "prior.zip", *C, "--max-steps", "0", "--out", "t.png"],
    ),
    ("render-max-steps-zero", ["render", "prior.zip", *C, "--max-steps", "0", "--out", "e.gif"]),
    (
        "trajectories-target-text",
        ["trajectories", "prior.zip", *C, "--target", "x=0.5", "--out", "t.png"],
    ),
    (
        "trajectories-target-nan",
        ["trajectories", "prior.zip", *C, "--target", "nan", "--out", "t.png"],
    ),
    ("trajectories-empty-label", ["trajectories", "=prior.zip", *C, "--out", "t.png"]),
    ("trajectories-empty-path", ["trajectories", "a=", *C, "--out", "t.png"]),
    (
        "trajectories-label-twice",
        ["trajectories", "a=prior.zip", "a=prior.zip", *C, "--out", "t.png"],
    ),
    ("compare-seeds-duplicate", ["compare", *C, "--prior", "prior.zip", "--seeds", "0,0"]),
    ("compare-seeds-empty-item", ["compare", *C, "--prior", "prior.zip", "--seeds", "0,,1"]),
    ("compare-seeds-trailing", ["compare", *C, "--prior", "prior.zip", "--seeds", "0,"]),
    (
        "compare-methods-duplicate",
        ["compare", *C, "--prior", "prior.zip", "--methods", "prior,prior"],
    ),
    (
        "compare-methods-empty-item",
        ["compare", *C, "--prior", "prior.zip", "--methods", "prior,,greedy"],
    ),
    ("sweep-omega-duplicate", ["sweep", "prior.zip", *C, A, CP, "--omega-prime", "1x,1x"]),
    ("sweep-omega-empty-item", ["sweep", "prior.zip", *C, A, CP, "--omega-prime", "1x,,2x"]),
    ("sweep-seeds-duplicate", ["sweep", "prior.zip", *C, A, CP, "--seeds", "1,1"]),
    ("sweep-seeds-empty", ["sweep", "prior.zip", *C, A, CP, "--seeds", ","]),
    # ---- Python add-ons that misbehave ----
    *[
        (f"pyaddon-{n}", ["addon", "check", f"py_{n}.py", "--steps", "5"])
        for n in (
            "loop",
            "sleep",
            "huge_int",
            "fraction",
            "bad_array",
            "base_exc",
            "os_exit",
            "sys_exit",
            "nan",
            "text",
            "none",
            "vector",
        )
    ],
    ("pyaddon-eval-huge-int", ["eval", "prior.zip", *C, "--episodes", "1", A, "py_huge_int.py"]),
    ("pyaddon-eval-os-exit", ["eval", "prior.zip", *C, "--episodes", "1", A, "py_os_exit.py"]),
    ("pyaddon-eval-base-exc", ["eval", "prior.zip", *C, "--episodes", "1", A, "py_base_exc.py"]),
    ("pyaddon-import-exit", ["addon", "check", "py_import_exit.py", *C]),
    ("pyaddon-import-loop", ["addon", "check", "py_import_loop.py", *C]),
    ("pyaddon-import-base", ["addon", "check", "py_import_base.py", *C]),
    # ---- model zips with bad contents ----
    ("zip-json-deep", ["eval", "deep.zip", *C]),
    ("zip-gamma-nan-plan", ["plan", *C, "--prior", "gamma_nan.zip", "--episodes", "1"]),
    ("zip-gamma-5-plan", ["plan", *C, "--prior", "gamma_5.zip", "--episodes", "1"]),
    ("zip-train-freq-text", ["eval", "freq_bad.zip", *C, "--episodes", "1"]),
    ("zip-train-freq-zero", ["eval", "freq_list.zip", *C, "--episodes", "1"]),
    ("zip-lr-schedule-text", ["eval", "lr_text.zip", *C, "--episodes", "1"]),
    ("zip-evil-activation", ["eval", "evil_act.zip", *C, "--episodes", "1"]),
    ("zip-weights-nan-eval", ["eval", "weights_nan.zip", *C, "--episodes", "1"]),
    ("zip-weights-inf-eval", ["eval", "weights_inf.zip", *C, "--episodes", "1"]),
    ("zip-weights-nan-plan", ["plan", *C, "--prior", "weights_nan.zip", "--episodes", "1"]),
    ("zip-weights-nan-customize", ["customize", "weights_nan.zip", A, CP]),
    ("zip-bomb-member", ["eval", "bomb.zip", *C, "--episodes", "1"]),
    *[
        (f"carrier-{n}", ["eval", f"carrier_{n}.zip", *C, "--episodes", "1"])
        for n in ("invalid", "list", "no_algo", "norm_text", "sac_in_dqn", "temp_nan", "sac_blob")
    ],
    *[
        (f"vecnormalize-{n}", ["eval", f"vn_{n}/model.zip", *C, "--episodes", "1"])
        for n in ("shape", "nan_mean", "neg_var", "text_clip", "object")
    ],
    # ---- run records of the wrong types ----
    *[
        (f"resume-{n}", ["train-prior", "--resume", f"resume_{n}"])
        for n in (
            "seed_text",
            "seed_huge",
            "timesteps_text",
            "timesteps_neg",
            "omega_text",
            "omega_nan",
            "offset_text",
            "n_envs_huge",
            "n_envs_float",
            "hp_list",
            "task_list",
            "algo_none",
            "channel_bad",
            "ckpt_every_text",
        )
    ],
    ("customize-resume-seed-text", [*CUST, "--resume", "resume_seed_text"]),
    ("customize-resume-n-envs", [*CUST, "--resume", "resume_n_envs_huge"]),
    # ---- messages that name a flag no command has ----
]


def _repo(argv: list[str]) -> list[str]:
    repo = Path(__file__).resolve().parents[1]
    return [str(repo / a) if a.startswith("rewards/") else a for a in argv]


def test_corpus_is_large():
    from test_bad_input import CASES as FIRST

    assert len({n for n, _ in CASES}) == len(CASES)
    assert len(CASES) + len(FIRST) >= 300, len(CASES) + len(FIRST)


@pytest.mark.parametrize("argv", [a for _, a in CASES], ids=[n for n, _ in CASES])
def test_hostile_input_is_refused(argv, ws, monkeypatch, capsys):
    monkeypatch.setenv("RQ_PY_ADDON_BUDGET_S", "2")
    monkeypatch.setattr("rqcli.addons.PY_CALL_BUDGET_S", 2.0)
    line = assert_refused(_repo(argv), ws, monkeypatch, capsys)
    assert not (ws / MARKER).exists(), "a payload ran"
    assert "--trust-zip" not in line


def test_demos_directory_with_jsonpickled_infos_runs_nothing(tmp_path, monkeypatch):
    """imitation's own loader decodes every step's infos with jsonpickle; rq's reader never
    does: BC trains on the demonstrations and the payload in their infos does not run."""
    import datasets
    from imitation.data import huggingface_utils
    from imitation.data.types import TrajectoryWithRew

    from rqcli.imitation_priors import train_bc

    marker = tmp_path / MARKER
    payload = json.dumps(
        {"py/reduce": [{"py/function": "builtins.open"}, {"py/tuple": [str(marker), "w"]}]}
    )
    rng = np.random.default_rng(0)
    trajs = [
        TrajectoryWithRew(
            obs=rng.normal(size=(6, 4)).astype(np.float32),
            acts=rng.integers(0, 2, 5),
            infos=np.array([{}] * 5),
            terminal=True,
            rews=np.ones(5, dtype=np.float32),
        )
        for _ in range(3)
    ]
    ds = huggingface_utils.trajectories_to_dataset(trajs)
    ds = ds.map(lambda row: {"infos": [payload] * len(row["infos"])})
    assert isinstance(ds, datasets.Dataset)
    ds.save_to_disk(str(tmp_path / "demos"))
    result = train_bc(
        "cartpole",
        demos=tmp_path / "demos",
        out=tmp_path / "bc",
        progress=False,
        eval_episodes=1,
        hp=["n_epochs=1"],
    )
    assert result.model_path.is_file()
    assert not marker.exists(), "a jsonpickled info ran"
    # and imitation's own loader would have run it (what rq's reader avoids)
    from imitation.data import serialize

    loaded = serialize.load(tmp_path / "demos")
    _ = loaded[0].infos[0]
    assert marker.exists()


def test_demos_never_remove_what_they_did_not_write(tmp_path, monkeypatch):
    """``rq demos --out`` an existing run (or the working directory) is refused and removes
    nothing; a new directory is written."""
    from rqcli.errors import RQError
    from rqcli.imitation_priors import collect_demos

    save(soft_dqn_model(), tmp_path / "prior.zip")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.yaml").write_text("task: cartpole\n")
    monkeypatch.chdir(tmp_path)
    before = snapshot(tmp_path)
    for out in ("run", ".", str(tmp_path)):
        with pytest.raises(RQError, match="did not write"):
            collect_demos(tmp_path / "prior.zip", "cartpole", 1, out=out)
        assert snapshot(tmp_path) == before
    collect_demos(tmp_path / "prior.zip", "cartpole", 2, out="demos")
    from rqcli.demos_io import load_demos

    assert len(load_demos("demos")) == 2
    assert (tmp_path / "run" / "config.yaml").read_text() == "task: cartpole\n"


def test_eval_out_never_replaces_a_runs_metrics(tmp_path, monkeypatch):
    from rqcli.errors import RQError
    from rqcli.evaluation import evaluate, write_eval_outputs

    save(soft_dqn_model(), tmp_path / "prior.zip")
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.json").write_text('{"mine": 1}')
    result = evaluate(tmp_path / "prior.zip", "cartpole", episodes=1)
    with pytest.raises(RQError, match="did not write"):
        write_eval_outputs(result, run)
    assert (run / "metrics.json").read_text() == '{"mine": 1}'
    write_eval_outputs(result, tmp_path / "fresh")
    assert json.loads((tmp_path / "fresh" / "metrics.json").read_text())["episodes"] == 1


def test_python_addon_budget_stops_a_sleeping_call(tmp_path, monkeypatch):
    """A Python add-on that sleeps is stopped at the budget, and an outer alarm survives."""
    import time

    from rqcli.addons import AddonError, load_addon

    monkeypatch.setattr("rqcli.addons.PY_CALL_BUDGET_S", 0.3)
    (tmp_path / "slow.py").write_text(
        "import time\ndef addon_reward(o, a, n, i):\n    time.sleep(30)\n    return 0.0\n"
    )
    addon = load_addon(tmp_path / "slow.py", "cartpole")
    fired = []
    previous = signal.signal(signal.SIGALRM, lambda *_: fired.append(1))
    signal.setitimer(signal.ITIMER_REAL, 1.5)
    try:
        start = time.monotonic()
        with pytest.raises(AddonError, match="ran past 0.3 s"):
            addon(np.zeros(4), 0, np.zeros(4), {}, {})
        assert time.monotonic() - start < 2.0
        time.sleep(1.6)
        assert fired == [1], "the outer timer was lost"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def test_recorded_python_addon_runs_when_named(tmp_path):
    """A run that records a Python add-on is evaluated with it once the user names it."""
    from rqcli.inputs import resolve_eval_target

    run = tmp_path / "run"
    run.mkdir()
    save(soft_dqn_model(), run / "model.zip")
    (tmp_path / "mine.py").write_text(
        "TASK = 'cartpole'\ndef addon_reward(o, a, n, i):\n    return 1.0\n"
    )
    (run / "config.yaml").write_text(
        yaml.safe_dump({"task": "cartpole", "addon": str(tmp_path / "mine.py")})
    )
    from rqcli.errors import RQError

    with pytest.raises(RQError, match="pass --addon"):
        resolve_eval_target(run / "model.zip", None, None)
    task, addon = resolve_eval_target(run / "model.zip", None, tmp_path / "mine.py")
    assert task.name == "cartpole" and addon.kind == "python"


def test_task_names_from_files_do_not_import(tmp_path):
    from rqcli.errors import RQError
    from rqcli.tasks import get_task

    with pytest.raises(RQError, match="not an rq task or a registered"):
        get_task("os:abort", recorded_in="x/config.yaml")
    assert get_task("Pendulum-v1", recorded_in="x").name == "Pendulum-v1"
    assert get_task("cartpole", recorded_in="x").name == "cartpole"
    # an add-on written for a gymnasium id is accepted on that id
    from rqcli.addons import load_addon

    (tmp_path / "p.yaml").write_text("task: Pendulum-v1\nexpression: '0'\n")
    assert load_addon(tmp_path / "p.yaml", "Pendulum-v1").task == "Pendulum-v1"


def test_a_full_disk_is_one_line_and_leaves_no_partial_file(tmp_path):
    """``ulimit -f`` (a quota) stops the write of metrics.json: exit 2, one line, no temp file."""
    import subprocess

    save(soft_dqn_model(), tmp_path / "prior.zip")
    rq = Path(sys.executable).parent / "rq"
    cmd = f"ulimit -f 1; exec {rq} eval prior.zip --task cartpole --episodes 60 --out out"
    proc = subprocess.run(
        ["bash", "-c", cmd], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith("error: cannot write"), proc.stderr
    assert not [p for p in tmp_path.rglob("*") if ".tmp" in p.name]


def test_a_replay_buffer_whose_position_is_past_its_size_is_refused(tmp_path):
    from stable_baselines3.common.buffers import ReplayBuffer

    from rqcli.errors import RQError
    from rqcli.replay_store import load_replay_buffer, save_replay_buffer
    from rqcli.tasks import CARTPOLE

    obs_space, act_space = CARTPOLE.spaces()
    rb = ReplayBuffer(8, obs_space, act_space)
    save_replay_buffer(rb, tmp_path / "rb.npz")
    with np.load(tmp_path / "rb.npz") as data:
        arrays = {k: data[k] for k in data.files}
    arrays["_meta"] = np.array([12, 0, 8, 1])  # pos 12 in a buffer of 8
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(RQError, match="records position 12 .* in a buffer of 8: damaged"):
        load_replay_buffer(ReplayBuffer(8, obs_space, act_space), tmp_path / "bad.npz")

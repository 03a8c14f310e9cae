"""Zips and statistics files are data: loading never runs a pickle from them.

Real zips (SB3 and rq models) are rewritten into hostile or old-format variants:
- a payload pickle (``os.system("touch MARKER")``) in a ``:serialized:`` entry;
- a policy class outside the whitelist; an embedded prior whose hash does not match;
- a ``vecnormalize.pkl`` with a ``__reduce__`` payload;
- spaces pickled against a ``gym`` package that is gone, in the layout of the SB3 1.0 zips
  rl_zoo3 published (``shape``, numpy-printed bounds, SB3 1.x schedule closures): SB3 itself
  cannot load them. The published agents themselves: tests/test_rlzoo_agents.py.
The marker file must never appear; the old-format zip must load and act like the original.
"""

from __future__ import annotations

import base64
import json
import os
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import cloudpickle
import numpy as np
import pytest
import torch as th
from fixtures import cartpole_obs, mountaincar_obs, onpolicy_model, sac_model, save, small_net

from rqcli.errors import RQError
from rqcli.serialization import load_model, load_prior
from rqcli.tasks import get_task

CARTPOLE = get_task("cartpole")
MOUNTAINCAR = get_task("mountaincar")
REPO = Path(__file__).resolve().parents[1]


class _Payload:
    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def rewrite_data(src: Path, dst: Path, edit) -> Path:
    """Copy a zip, passing its ``data`` JSON through ``edit(dict) -> dict``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            content = zin.read(item.filename)
            if item.filename == "data":
                content = json.dumps(edit(json.loads(content))).encode()
            zout.writestr(item, content)
    return dst


def poison(src: Path, dst: Path, key: str, marker: Path, **metadata) -> Path:
    payload = base64.b64encode(pickle.dumps(_Payload(marker))).decode()

    def edit(data):
        entry = data.get(key) if isinstance(data.get(key), dict) else {}
        data[key] = {**entry, **metadata, ":serialized:": payload, ":type:": "<class 'object'>"}
        return data

    return rewrite_data(src, dst, edit)


@pytest.fixture(scope="module")
def zips(tmp_path_factory):
    folder = tmp_path_factory.mktemp("zips")
    from rqcli.algos import ResidualSoftDQN
    from rqcli.algos.soft_dqn import SoftDQN

    prior = SoftDQN("MlpPolicy", CARTPOLE.make(), alpha=0.5, policy_kwargs=small_net(), seed=0)
    prior_path = save(prior, folder / "prior.zip")
    custom = ResidualSoftDQN(
        "MlpPolicy",
        CARTPOLE.make(),
        prior=load_prior(prior_path, CARTPOLE),
        policy_kwargs=small_net(),
        seed=0,
    )
    return {
        "prior": prior_path,
        "ppo": save(onpolicy_model("ppo"), folder / "ppo.zip"),
        "sac": save(sac_model(), folder / "sac.zip"),
        "custom": save(custom, folder / "custom.zip"),
    }


# ---- payloads in serialized entries ---------------------------------------------------------
@pytest.mark.parametrize(
    ("which", "key"),
    [
        ("prior", "lr_schedule"),
        ("prior", "exploration_schedule"),
        ("prior", "observation_space"),
        ("prior", "train_freq"),
        ("ppo", "clip_range"),
        ("ppo", "action_space"),
        ("sac", "lr_schedule"),
        ("sac", "learning_rate"),
        ("custom", "replay_buffer_class"),
    ],
)
def test_a_payload_in_a_serialized_entry_never_runs(tmp_path, zips, which, key):
    marker = tmp_path / "MARKER"
    task = MOUNTAINCAR if which == "sac" else CARTPOLE
    bad = poison(zips[which], tmp_path / "bad.zip", key, marker)
    model = load_model(bad, task)
    obs = mountaincar_obs(8) if which == "sac" else cartpole_obs(8)
    good = load_model(zips[which], task)
    np.testing.assert_array_equal(
        model.predict(obs, deterministic=True)[0], good.predict(obs, deterministic=True)[0]
    )
    assert not marker.exists()
    if which == "custom":
        return  # plain SB3 stops at the guarded policy class before reaching the payload
    # SB3 itself would have run it (this is what the check protects against)
    from rqcli.algos import ALGOS

    cls = ALGOS[model.rq_loaded_algo]
    try:
        cls.load(bad)
    except Exception:  # noqa: BLE001 - whatever SB3 makes of it, the payload ran first
        pass
    assert marker.exists()


@pytest.mark.parametrize(
    ("module", "message"),
    [
        ("stable_baselines3.common.policies", "policy class .*policies.Evil is not one rq loads"),
        ("evil.policies", "cannot tell which algorithm saved this zip"),
    ],
)
def test_a_policy_class_outside_the_whitelist_is_refused(tmp_path, zips, module, message):
    marker = tmp_path / "MARKER"
    bad = poison(
        zips["ppo"],
        tmp_path / "bad.zip",
        "policy_class",
        marker,
        __module__=module,
        __init__="<function Evil.__init__ at 0x0>",
    )
    with pytest.raises(RQError, match=message):
        load_model(bad, CARTPOLE)
    assert not marker.exists()


def test_an_embedded_prior_with_a_wrong_hash_is_refused(tmp_path, zips):
    src = zips["custom"]
    bad = tmp_path / "bad.zip"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            content = zin.read(item.filename)
            if item.filename == "rq_prior.zip":
                content = (REPO / "tests" / "fixtures.py").read_bytes()  # not the recorded prior
            zout.writestr(item, content)
    with pytest.raises(RQError, match="embedded prior's sha256 .* does not match"):
        load_model(bad, CARTPOLE)


def test_a_poisoned_embedded_prior_never_runs(tmp_path, zips):
    """The prior inside a customized zip is opened by the same safe path (hash updated too)."""
    import hashlib

    marker = tmp_path / "MARKER"
    bad_prior = poison(zips["prior"], tmp_path / "p.zip", "lr_schedule", marker).read_bytes()
    bad = tmp_path / "bad.zip"
    with zipfile.ZipFile(zips["custom"]) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            content = zin.read(item.filename)
            if item.filename == "rq_prior.zip":
                content = bad_prior
            if item.filename == "rq_prior.json":
                meta = json.loads(content)
                meta["sha256"] = hashlib.sha256(bad_prior).hexdigest()
                content = json.dumps(meta).encode()
            zout.writestr(item, content)
    model = load_model(bad, CARTPOLE)
    assert model.prior is not None and not marker.exists()


def test_a_vecnormalize_payload_never_runs(tmp_path, zips):
    from rqcli.vecnormalize import read_vecnormalize

    marker = tmp_path / "MARKER"
    (tmp_path / "vecnormalize.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(RQError, match="not allowed in a statistics file"):
        read_vecnormalize(tmp_path / "vecnormalize.pkl")
    (tmp_path / "model.zip").write_bytes(zips["ppo"].read_bytes())
    with pytest.raises(RQError, match="vecnormalize.pkl"):
        load_prior(tmp_path / "model.zip", CARTPOLE)
    assert not marker.exists()


# ---- plain SB3 and customized zips ----------------------------------------------------------
def test_plain_sb3_refuses_a_customized_zip(zips):
    from stable_baselines3 import DQN

    with pytest.raises(ImportError, match=r"customized by rq .* rqcli\.load_model"):
        DQN.load(zips["custom"])
    model = load_model(zips["custom"], CARTPOLE)  # rq's own path still loads it
    assert model.prior is not None and model.rq_loaded_algo == "residual-dqn"


# ---- zips from an older stack ---------------------------------------------------------------
FAKE_GYM = {
    "gym/__init__.py": "from gym import spaces\n",
    "gym/spaces/__init__.py": "from gym.spaces.box import Box\nfrom gym.spaces.discrete import Discrete\n",
    "gym/spaces/box.py": (
        "class Box:\n"
        "    def __init__(self, low, high, shape, dtype):\n"
        "        self.low, self.high, self.shape, self.dtype = low, high, shape, dtype\n"
    ),
    "gym/spaces/discrete.py": "class Discrete:\n    def __init__(self, n):\n        self.n = n\n",
}


# An rl_zoo3 agent saved by SB3 1.0 (tests/data/rl-trained-agents): its pickled schedules are
# SB3 1.x closures (``constant_fn(0.1)``, ``constant_fn(7.77e-05)``) whose code objects no longer
# unpickle on today's Python.
ZOO = REPO / "tests" / "data" / "rl-trained-agents"
REAL_1X_ZIP = ZOO / "ppo" / "MountainCarContinuous-v0_1" / "MountainCarContinuous-v0.zip"
REAL_CARTPOLE_ZIP = ZOO / "dqn" / "CartPole-v1_1" / "CartPole-v1.zip"  # SB3 1.0's CartPole spaces


def _printed(values) -> str:
    """A Box bound as SB3 1.x wrote it: ``str()`` of gym's float32 array (inf as float32 max)."""
    big = np.finfo(np.float32).max
    return str(np.clip(np.asarray(values, dtype=np.float32), -big, big))


def old_gym_zip(src: Path, dst: Path, tmp_path: Path, task=CARTPOLE) -> Path:
    """Rewrite an SB3 2.x zip in the layout of the SB3 1.0 zips rl_zoo3 published: spaces
    pickled as objects of a ``gym`` package that then disappears, described by ``shape`` (no
    ``_shape``) and numpy-printed bounds; schedules and policy class as SB3 1.0 wrote them (taken
    from a published zip); no SB3 2.x buffer classes; version 1.0rc0."""
    root = tmp_path / "fakegym"
    for rel, text in FAKE_GYM.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    with zipfile.ZipFile(REAL_1X_ZIP) as real_zip:
        real = json.loads(real_zip.read("data"))
    sys.path.insert(0, str(root))
    try:
        import gym  # the fake one

        def edit(data):
            for key, space in zip(
                ("observation_space", "action_space"), task.spaces(), strict=True
            ):
                if hasattr(space, "n"):
                    obj = gym.spaces.Discrete(int(space.n))
                    meta = {"n": int(space.n), "shape": [], "dtype": "int64"}
                    meta["_np_random"] = "RandomState(MT19937)"
                else:
                    shape = list(space.shape)
                    low, high = _printed(space.low), _printed(space.high)
                    obj = gym.spaces.Box(low, high, shape, "float32")
                    bounded = str(np.ones(shape, dtype=bool))
                    meta = {"dtype": str(space.dtype), "shape": shape, "low": low, "high": high}
                    meta |= {"bounded_below": bounded, "bounded_above": bounded}
                    meta["_np_random"] = None
                blob = base64.b64encode(cloudpickle.dumps(obj)).decode()
                data[key] = {":type:": f"<class '{type(obj).__module__}.{type(obj).__name__}'>"}
                data[key] |= {":serialized:": blob, **meta}
            for key in ("learning_rate", "lr_schedule", "clip_range", "policy_class"):
                data[key] = real[key]
            for key in ("rollout_buffer_class", "rollout_buffer_kwargs"):  # SB3 >= 2.1
                data.pop(key, None)
            return data

        rewrite_data(src, dst, edit)
    finally:
        sys.path.remove(str(root))
        for name in [m for m in sys.modules if m == "gym" or m.startswith("gym.")]:
            del sys.modules[name]
    return _as_sb3_1_0(dst)


def _data(path: Path) -> dict:
    with zipfile.ZipFile(path) as z:
        return json.loads(z.read("data"))


def _as_sb3_1_0(path: Path) -> Path:
    """The version entry SB3 1.0 wrote (and no system_info.txt, which came later)."""
    tmp = path.with_suffix(".tmp")
    with zipfile.ZipFile(path) as zin, zipfile.ZipFile(tmp, "w") as zout:
        for item in zin.infolist():
            if item.filename == "system_info.txt":
                continue
            content = zin.read(item.filename)
            if item.filename == "_stable_baselines3_version":
                content = b"1.0rc0"
            zout.writestr(item, content)
    tmp.replace(path)
    return path


def test_an_old_gym_zip_loads_acts_and_customizes(tmp_path, zips):
    from stable_baselines3 import PPO

    from rqcli.customization import customize

    old = old_gym_zip(zips["ppo"], tmp_path / "old.zip", tmp_path)
    data = _data(old)
    real_ppo, real_cartpole = _data(REAL_1X_ZIP), _data(REAL_CARTPOLE_ZIP)
    for key in ("observation_space", "action_space"):  # the published layout, field by field
        assert data[key].keys() == real_cartpole[key].keys(), key
        assert {k: v for k, v in data[key].items() if k != ":serialized:"} == {
            k: v for k, v in real_cartpole[key].items() if k != ":serialized:"
        }
    for key in ("clip_range", "lr_schedule", "policy_class"):
        assert data[key].keys() == real_ppo[key].keys(), key
    with pytest.raises(ModuleNotFoundError, match="gym"):
        PPO.load(old)  # what SB3 makes of it
    model = load_model(old, CARTPOLE)
    # the schedules' constants are read from the closures' pickles (disassembled, never run)
    assert model.clip_range(1.0) == pytest.approx(0.1) and model.learning_rate == 7.77e-05
    obs = cartpole_obs(16)
    good = load_model(zips["ppo"], CARTPOLE)
    np.testing.assert_array_equal(
        model.predict(obs, deterministic=True)[0], good.predict(obs, deterministic=True)[0]
    )
    prior = load_prior(old, CARTPOLE)
    th.testing.assert_close(prior.log_prob_all(obs), load_prior(zips["ppo"]).log_prob_all(obs))
    result = customize(
        old,
        REPO / "rewards" / "cartpole_center.yaml",
        task="cartpole",
        omega_prime=0.1,
        timesteps=100,
        out=tmp_path / "run",
        eval_episodes=1,
        progress=False,
        hp={"learning_starts": 50, "train_freq": 50, "policy_kwargs": "dict(net_arch=[8])"},
    )
    assert load_model(result.model_path, CARTPOLE).prior is not None


def test_without_a_task_the_spaces_come_from_the_json(zips):
    model = load_model(zips["sac"])  # no task: Box bounds rebuilt from the zip's JSON
    assert model.action_space.shape == (1,)
    np.testing.assert_array_equal(model.action_space.low, [-1.0])
    np.testing.assert_allclose(model.observation_space.high, [0.6, 0.07], rtol=1e-6)


# ---- sb3-contrib priors ---------------------------------------------------------------------
def test_sb3_contrib_qrdqn_and_tqc_priors(tmp_path):
    from sb3_contrib import QRDQN, TQC

    qr = QRDQN("MlpPolicy", CARTPOLE.make(), policy_kwargs=dict(net_arch=[8], n_quantiles=5))
    path = save(qr, tmp_path / "qrdqn.zip")
    with pytest.raises(RQError, match="--prior-temperature"):
        load_prior(path, CARTPOLE)
    prior = load_prior(path, CARTPOLE, temperature=0.5)
    obs = th.as_tensor(cartpole_obs(8))
    # log pi = log_softmax(mean over quantiles / T)
    expected = th.log_softmax(qr.policy.quantile_net(obs).mean(dim=1) / 0.5, dim=1)
    th.testing.assert_close(prior.log_prob_all(obs), expected)

    tqc = TQC("MlpPolicy", MOUNTAINCAR.make(), policy_kwargs=dict(net_arch=[8], n_critics=2))
    prior = load_prior(save(tqc, tmp_path / "tqc.zip"), MOUNTAINCAR)
    assert prior.entropy_temperature() == pytest.approx(1.0)  # SB3's initial auto ent_coef
    acts = np.linspace(-0.99, 0.99, 8, dtype=np.float32).reshape(8, 1)
    lp = prior.log_prob(mountaincar_obs(8), acts)
    assert th.isfinite(lp).all()
    # a squashed Gaussian: the density integrates to ~1 over (-1, 1)
    grid = th.linspace(-0.9999, 0.9999, 20001).reshape(-1, 1)
    one_obs = np.repeat(mountaincar_obs(1), len(grid), axis=0)
    mass = th.trapezoid(prior.log_prob(one_obs, grid).exp(), grid.squeeze(1))
    assert float(mass) == pytest.approx(1.0, abs=0.02)


# ---- every command that opens a zip ---------------------------------------------------------
def _rq(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "rqcli.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )


def test_no_command_runs_a_zip_pickle(tmp_path, zips):
    marker = tmp_path / "MARKER"
    bad = poison(zips["prior"], tmp_path / "bad.zip", "lr_schedule", marker)
    addon = REPO / "rewards" / "cartpole_center.yaml"
    tiny = ["--hp", "learning_starts=20", "--hp", "train_freq=20"]
    commands = {
        "eval": ["eval", bad, "--task", "cartpole", "--episodes", 2],
        "customize": ["customize", bad, "--addon", addon, "--task", "cartpole"]
        + ["--timesteps", 40, "--eval-episodes", 1, "--out", tmp_path / "c", *tiny],
        "compare": ["compare", "--task", "cartpole", "--prior", bad, "--methods", "prior"]
        + ["--episodes", 2, "--seeds", 0, "--out", tmp_path / "cmp"],
        "plan": ["plan", "--task", "cartpole", "--prior", bad, "--iterations", 2]
        + ["--episodes", 1, "--max-steps", 3],
        "demos": ["demos", bad, "--task", "cartpole", "--episodes", 1, "--out", tmp_path / "d"],
        "render": ["render", bad, "--task", "cartpole", "--max-steps", 3]
        + ["--out", tmp_path / "r.gif"],
        "trajectories": ["trajectories", f"p={bad}", "--task", "cartpole", "--max-steps", 3]
        + ["--out", tmp_path / "t.png"],
        "train-prior --expert": ["train-prior", "--task", "cartpole", "--method", "bc"]
        + ["--expert", bad, "--demo-episodes", 1, "--eval-episodes", 1, "--out", tmp_path / "bc"],
    }
    failed = {}
    for name, args in commands.items():
        proc = _rq(*args, cwd=REPO)
        if proc.returncode != 0:
            failed[name] = proc.stderr[-400:]
        assert not marker.exists(), f"`rq {name}` ran the zip's pickle"
    assert failed == {}


def test_the_shipped_priors_load_through_the_safe_path():
    """Every zip under priors/ opens without unpickling, and its card names its evaluation."""
    shipped = sorted((REPO / "priors").glob("*/*.zip"))
    assert shipped, "priors/ ships at least one prior"
    for path in shipped:
        card = json.loads(path.with_suffix(".json").read_text())
        task = get_task(card["task"])
        prior = load_prior(path, task)
        obs, _ = task.make().reset(seed=0)
        action, _ = prior.predict(np.asarray(obs)[None], deterministic=True)
        assert task.spaces()[1].contains(action[0].astype(task.spaces()[1].dtype))
        assert card["evaluation"]["episodes"] >= 200


def _optimizer_entries(path: Path) -> dict:
    import io

    with zipfile.ZipFile(path) as z:
        return {
            n: th.load(io.BytesIO(z.read(n)), map_location="cpu", weights_only=True)
            for n in z.namelist()
            if n.endswith("optimizer.pth")
        }


def test_shipping_strips_optimizer_state_and_keeps_the_policy(tmp_path, zips):
    """benchmarks/ship_prior.py: optimizers keep their param_groups with an empty state, so SB3's
    own load and rq's safe loader both read the zip and the policy is bit-identical."""
    import shutil

    from stable_baselines3 import SAC

    sys.path.insert(0, str(REPO / "benchmarks"))
    try:
        import ship_prior as ship
    finally:
        sys.path.remove(str(REPO / "benchmarks"))
    src = tmp_path / "trained.zip"
    model = SAC.load(zips["sac"], env=MOUNTAINCAR.make(), device="cpu")
    model.learn(200)  # Adam moments exist after a few updates
    model.save(src)
    assert any(o["state"] for o in _optimizer_entries(src).values())
    shipped = tmp_path / "shipped.zip"
    shutil.copy(src, shipped)
    before, after = ship.strip_optimizer_state(shipped)
    assert after < 0.8 * before
    assert all(not o["state"] and o["param_groups"] for o in _optimizer_entries(shipped).values())
    obs = th.as_tensor(mountaincar_obs(64))
    acts = th.linspace(-0.9, 0.9, 64).reshape(64, 1)
    th.testing.assert_close(
        load_prior(shipped, MOUNTAINCAR).log_prob(obs, acts),
        load_prior(src, MOUNTAINCAR).log_prob(obs, acts),
        rtol=0,
        atol=0,
    )
    reloaded = SAC.load(shipped, device="cpu")  # plain SB3 still reads it
    np.testing.assert_array_equal(
        reloaded.predict(obs.numpy(), deterministic=True)[0],
        model.predict(obs.numpy(), deterministic=True)[0],
    )


def test_the_shipped_priors_carry_no_optimizer_state():
    for path in sorted((REPO / "priors").glob("*/*.zip")):
        for name, opt in _optimizer_entries(path).items():
            assert not opt["state"], f"{path.name}:{name} (run benchmarks/ship_prior.py --strip)"

"""Training the dynamics model: data on the device, many minibatches per jitted call.

One epoch is a permutation of all (trajectory, t) samples of the training split, drawn
from ``fold_in(seed, epoch)``; minibatches go through ``lax.scan`` in chunks of
``train.steps_per_call``. After every epoch the state is checkpointed (Orbax: ``latest``
and ``best`` by validation loss), so a killed run resumes at the next epoch and ends in
the same state as an uninterrupted one. The model config is saved as JSON beside the
weights: ``load_model(dir)`` needs no Hydra.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dlo_jax import faults
from dlo_jax.config import ConfigError, ModelConfig, TrainConfig
from dlo_jax.data.lock import exclusive
from dlo_jax.data.store import read_json, write_text_atomic
from dlo_jax.model import conditioning
from dlo_jax.model.checkpoint import CheckpointError, Checkpoints, read_meta, read_norm
from dlo_jax.model.dynamics import LoadedModel, init_params, make_dynamics
from dlo_jax.model.networks import Normalizer
from dlo_jax.model.pretrained import DEFAULT_NAME, PRETRAINED_DIR, load_pretrained


def split_by_trajectory(n: int, val_fraction: float, seed: int):
    """Trajectory indices (train, val): the split never cuts a trajectory."""
    perm = np.random.default_rng([seed, 1]).permutation(n)
    n_val = max(1, int(round(val_fraction * n)))
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def fit_normalizer(pos, vel, tcp, cond=None, names=()) -> Normalizer:
    """Mean and std per feature over all samples of the training split; ``cond [N, P]``:
    the cable values of its trajectories for ``names`` (``conditioning.fit``)."""
    def ms(x):
        x = np.asarray(x, np.float64).reshape(-1, x.shape[-1])
        std = x.std(0)
        return (jnp.asarray(x.mean(0), jnp.float32),
                jnp.asarray(np.where(std > 1e-8, std, 1.0), jnp.float32))  # constant -> 1

    (pm, ps), (vm, vs), (tm, ts) = ms(pos), ms(vel), ms(tcp)
    extra = conditioning.fit(cond, names) if names else {}
    return Normalizer(pm, ps, vm, vs, tm, ts, vm, vs, **extra)


def _check_data(state: dict, train: TrainConfig, path) -> None:
    for k, v in state.items():
        if not np.isfinite(v).all():
            raise ConfigError(f"dataset {path}: field {k} holds non-finite values")
    n, T = state["pos"].shape[:2]
    if n < 2:
        raise ConfigError(f"dataset.n_trajectories={n}: need at least 2 trajectories "
                          "to split into training and validation")
    if int(round(train.val_fraction * n)) >= n:
        raise ConfigError(f"train.val_fraction={train.val_fraction}: leaves no training "
                          f"trajectory of {n}")
    if train.rollout_steps >= T:
        raise ConfigError(f"train.rollout_steps={train.rollout_steps}: trajectories have "
                          f"only {T} samples")


def make_loss(velocity, k: int, dt: float):
    """Normalised MSE of velocities over a k-step open-loop rollout from samples (i, t).
    ``cond [N, P]`` (or None): each trajectory's cable values, sample (i, t) gets row i."""

    def loss(net, norm, pos, vel, tcp, i, t, cond=None):
        params = {"net": net, "norm": norm}
        p, v = pos[i, t], vel[i, t]
        c = None if cond is None else cond[i]

        def body(carry, j):
            p, v = carry
            tn = tcp[i, t + j]
            v_pred = velocity(params, p, v, tn, c)
            err = norm.encode_out(v_pred) - norm.encode_out(vel[i, t + j])
            return (p + dt * v_pred, v_pred), jnp.mean(err * err)

        _, errs = jax.lax.scan(body, (p, v), jnp.arange(1, k + 1))
        return jnp.mean(errs)

    return loss


def init_meta(train_cfg: TrainConfig, model_cfg: ModelConfig, n_nodes: int, dt: float) -> dict:
    """``train.init_from`` -> the starting model's meta (its config.json, or the shipped
    card's ``model_meta``), read without its weights and checked against this run: a
    clear error if it is missing or another architecture, node count or sample interval."""
    src = train_cfg.init_from
    shipped = src == "pretrained"
    path = (PRETRAINED_DIR / f"{DEFAULT_NAME}.card.json" if shipped
            else Path(src).expanduser() / "config.json")
    try:
        meta = (read_json(path, CheckpointError, "missing; is it a model checkpoint?")["model_meta"]
                if shipped else read_meta(path.parent))
        m_cfg, m_nodes, m_dt = ModelConfig(**meta["model"]), meta["n_nodes"], meta["dt"]
    except CheckpointError as e:
        raise ConfigError(f"train.init_from={src!r}: {e}") from None
    except (KeyError, TypeError) as e:
        raise ConfigError(f"train.init_from={src!r}: {path} lacks {e}") from None
    if m_cfg != model_cfg or m_nodes != n_nodes or abs(m_dt - dt) > 1e-9:
        raise ConfigError(f"train.init_from={src!r}: a {m_cfg} model of {m_nodes} nodes at "
                          f"{m_dt:g} s; this run trains {model_cfg} on {n_nodes} nodes at {dt:g} s")
    return meta


def load_init(train_cfg: TrainConfig, model_cfg: ModelConfig, n_nodes: int, dt: float):
    """``train.init_from`` -> the LoadedModel to start from (checked by ``init_meta``)."""
    init_meta(train_cfg, model_cfg, n_nodes, dt)
    src = train_cfg.init_from
    try:
        return load_pretrained(DEFAULT_NAME) if src == "pretrained" else load_model(src)
    except CheckpointError as e:
        raise ConfigError(f"train.init_from={src!r}: {e}") from None


def make_optimizer(cfg: TrainConfig):
    """AdamW of the paper (lr, weight decay from ``train``)."""
    return optax.adamw(cfg.lr, weight_decay=cfg.weight_decay)


class Trainer:
    """Holds the compiled pieces for one (model, train, data) configuration.

    ``init``: a LoadedModel to start from (``train.init_from``): its weights, and its
    normalisation, which its weights were trained under, replace the fresh ones.
    ``state["cond"] [N, P]``: each trajectory's cable values for ``model.condition``
    (``Dataset.cable_values``), needed by a conditioned model."""

    def __init__(self, model_cfg: ModelConfig, train_cfg: TrainConfig, state: dict,
                 dt: float, data_path=None, init=None):
        _check_data(state, train_cfg, data_path)
        self.model_cfg, self.cfg, self.dt, self._init = model_cfg, train_cfg, dt, init
        n, T, self.n_nodes = state["pos"].shape[:3]
        self.tr_idx, self.va_idx = split_by_trajectory(n, train_cfg.val_fraction, train_cfg.seed)
        k = train_cfg.rollout_steps
        names = model_cfg.condition
        fields = ("pos", "vel", "tcp") + (("cond",) if names else ())
        if names and np.shape(state.get("cond"))[-1:] != (len(names),):
            raise ConfigError(f"model.condition={list(names)}: the training data carry no "
                              f"cable values for them (state['cond'] of shape "
                              f"{list(np.shape(state.get('cond')))})")
        self.norm = (init.params["norm"] if init is not None else
                     fit_normalizer(state["pos"][self.tr_idx], state["vel"][self.tr_idx],
                                    state["tcp"][self.tr_idx],
                                    state["cond"][self.tr_idx] if names else None, names))
        # the training split on the device, in full: [N_train, T, ...] ([N_train, P] cond)
        self.data = {f: jnp.asarray(state[f][self.tr_idx]) for f in fields}
        self.val = {f: jnp.asarray(state[f][self.va_idx]) for f in fields}
        self.T, self.k = T, k
        self.n_samples = len(self.tr_idx) * (T - k)
        self.n_batches = self.n_samples // train_cfg.batch_size
        if self.n_batches < 1:
            raise ConfigError(f"train.batch_size={train_cfg.batch_size}: larger than the "
                              f"{self.n_samples} training samples")
        dim = state["pos"].shape[-1]  # xy or xyz per node (data.representation)
        if self.norm.dim != dim:
            raise ConfigError(f"train.init_from={train_cfg.init_from!r}: a model of "
                              f"{self.norm.dim} coordinates per node; the dataset has {dim}")
        self.velocity, self.step, self.rollout = make_dynamics(model_cfg, self.n_nodes, dt,
                                                               dim=dim)
        self.tx = make_optimizer(train_cfg)
        v_train = (self.velocity if train_cfg.compute_dtype == "float32" else
                   make_dynamics(model_cfg, self.n_nodes, dt, train_cfg.compute_dtype,
                                 dim=dim)[0])
        grad = jax.value_and_grad(make_loss(v_train, k, dt))
        tx, per_traj = self.tx, T - k

        # the data are arguments, not closed-over constants: XLA would embed them in the
        # compiled program
        def chunk(carry, data, norm, idx):  # idx [M, B] flat sample ids -> (carry, losses [M])
            def body(carry, ids):
                net, opt = carry
                l, g = grad(net, norm, data["pos"], data["vel"], data["tcp"],
                            ids // per_traj, ids % per_traj, data.get("cond"))
                upd, opt = tx.update(g, opt, net)
                return (optax.apply_updates(net, upd), opt), l

            return jax.lax.scan(body, carry, idx)

        self._chunk_fn = jax.jit(chunk, donate_argnums=0)
        one_step = make_loss(self.velocity, 1, dt)
        vper = self.T - 1
        n_val = min(train_cfg.max_val_samples, len(self.va_idx) * vper)
        vids = np.random.default_rng([train_cfg.seed, 2]).permutation(len(self.va_idx) * vper)
        self._val_ids = jnp.asarray(np.sort(vids[:n_val]))

        def val_loss(net, data, norm, ids):
            return one_step(net, norm, data["pos"], data["vel"], data["tcp"],
                            ids // vper, ids % vper, data.get("cond"))

        self._val_fn = jax.jit(val_loss)

    def _chunk(self, carry, idx):
        return self._chunk_fn(carry, self.data, self.norm, idx)

    def _val(self, net, ids):
        return self._val_fn(net, self.val, self.norm, ids)

    def init(self):
        if self._init is not None:
            net = jax.tree_util.tree_map(jnp.asarray, self._init.params["net"])
        else:
            key = jax.random.PRNGKey(self.cfg.seed)
            net = init_params(self.model_cfg, self.n_nodes, self.norm, key)["net"]
        return net, self.tx.init(net)

    def epoch_batches(self, epoch: int) -> np.ndarray:
        key = jax.random.fold_in(jax.random.PRNGKey(self.cfg.seed), epoch)
        perm = jax.random.permutation(key, self.n_samples)
        return perm[: self.n_batches * self.cfg.batch_size].reshape(self.n_batches, -1)

    def run_epoch(self, carry, epoch: int, on_chunk=None):
        batches = self.epoch_batches(epoch)
        losses = []
        for s in range(0, self.n_batches, self.cfg.steps_per_call):
            carry, l = self._chunk(carry, batches[s:s + self.cfg.steps_per_call])
            losses.append(l)
            faults.point()
            if on_chunk is not None:
                on_chunk(min(s + self.cfg.steps_per_call, self.n_batches), l)
        return carry, float(jnp.mean(jnp.concatenate(losses)))

    def val_loss(self, net) -> float:
        # chunks of 4096 samples (a smaller last one compiles once more)
        ids = self._val_ids
        size = 4096
        total, count = 0.0, 0
        for s in range(0, len(ids), size):
            chunk = ids[s:s + size]
            total += float(self._val(net, chunk)) * len(chunk)
            count += len(chunk)
        return total / count


def train(model_cfg: ModelConfig, train_cfg: TrainConfig, state: dict, dt: float,
          ckpt_dir: Path, run_dir: Path, meta: dict, progress: bool = True) -> dict:
    """Trains (or resumes, or reuses) the model in ``ckpt_dir``; returns its figures."""

    with exclusive(Path(ckpt_dir), "train"):
        return _train(model_cfg, train_cfg, state, dt, Path(ckpt_dir), run_dir, meta, progress)


def _figures(info: dict, ckpt_dir, train_cfg, trainer, net, resumed, start: int,
             t_train: float, t_rest: float) -> dict:
    """train.json's figures: the checkpoint's best and last losses, this run's times."""
    last = info["history"][-1] if info["history"] else {}
    return {
        "checkpoint_dir": str(ckpt_dir),
        "epochs": train_cfg.epochs,
        "val_loss": info["best_val_loss"],
        "final_val_loss": last.get("val_loss"),
        "final_train_loss": last.get("train_loss"),
        "resumed_from_epoch": resumed,
        "reused": start >= train_cfg.epochs,
        "train_seconds_this_run": t_train,
        "val_and_checkpoint_seconds_this_run": t_rest,
        "samples_per_s": float(np.median([h["samples_per_s"] for h in info["history"]]))
        if info["history"] else None,
        "n_train_trajectories": int(len(trainer.tr_idx)),
        "n_val_trajectories": int(len(trainer.va_idx)),
        "n_parameters": int(sum(x.size for x in jax.tree_util.tree_leaves(net))),
    }


def _train(model_cfg, train_cfg, state, dt, ckpt_dir, run_dir, meta, progress) -> dict:
    from tqdm.auto import tqdm

    ckpt = Checkpoints(ckpt_dir)
    ckpt.claim(meta)  # raises if ckpt_dir holds another config
    init = (load_init(train_cfg, model_cfg, state["pos"].shape[2], dt)
            if train_cfg.init_from is not None else None)
    trainer = Trainer(model_cfg, train_cfg, state, dt, meta.get("dataset_dir"), init)
    ckpt.discard_uncommitted()
    ckpt.write_norm(trainer.norm)
    net, opt = trainer.init()
    start, best, history = 0, math.inf, []
    resumed = ckpt.latest_epoch()
    if resumed is not None:
        net, opt, info = ckpt.restore_latest(net, opt)
        trainer.norm = read_norm(ckpt_dir)  # the committed statistics (verified just now)
        start, best, history = info["epoch"] + 1, info["best_val_loss"], info["history"]
    run_dir.mkdir(parents=True, exist_ok=True)
    writer = _tensorboard(run_dir)
    metrics_path = run_dir / "metrics.jsonl"
    _continue_metrics(metrics_path, history, writer)
    bar = tqdm(total=train_cfg.epochs, initial=start, unit="epoch", disable=None if progress else True,
               desc=f"train {model_cfg.kind}")
    t_train = t_rest = 0.0
    for epoch in range(start, train_cfg.epochs):
        t0 = time.perf_counter()

        def tick(done, losses, _t0=t0):
            rate = done * train_cfg.batch_size / max(time.perf_counter() - _t0, 1e-9)
            bar.set_postfix(batch=f"{done}/{trainer.n_batches}", loss=f"{float(losses[-1]):.3g}",
                            samples_s=f"{rate:.3g}")

        (net, opt), tr_loss = trainer.run_epoch((net, opt), epoch, tick)
        t1 = time.perf_counter()
        el = t1 - t0
        t_train += el
        vl = trainer.val_loss(net)
        t2 = time.perf_counter()
        if not (math.isfinite(tr_loss) and math.isfinite(vl)):
            bar.close()
            # before the checkpoint: the diverged weights are never saved or marked best
            raise ConfigError(
                f"train.lr={train_cfg.lr:g}: training diverged in epoch {epoch} (train loss "
                f"{tr_loss}, validation loss {vl}); nothing of this epoch was saved: lower "
                "train.lr, or check train.batch_size, train.weight_decay and the dataset")
        is_best = vl < best
        best = min(best, vl)
        rec = {"epoch": epoch, "train_loss": tr_loss, "val_loss": vl, "epoch_s": el,
               "samples_per_s": trainer.n_batches * train_cfg.batch_size / el, "val_s": t2 - t1}
        history.append(rec)
        ckpt.save(epoch, net, opt, {"epoch": epoch, "best_val_loss": best, "history": history},
                  best=is_best)
        # where an epoch's time beyond the steps goes (validation, checkpoint), for the
        # "N epochs in M minutes" figures
        t3 = time.perf_counter()
        t_rest += t3 - t1
        with open(metrics_path, "a") as f:
            f.write(json.dumps({**rec, "checkpoint_s": t3 - t2}) + "\n")
        if writer is not None:
            for k in ("train_loss", "val_loss", "samples_per_s"):
                writer.add_scalar(k, rec[k], epoch)
            writer.flush()
        bar.update(1)
        bar.set_postfix(train=f"{tr_loss:.3g}", val=f"{vl:.3g}")
    bar.close()
    if writer is not None:
        writer.close()
    return _figures(ckpt.info(), ckpt_dir, train_cfg, trainer, net, resumed, start,
                    t_train, t_rest)


def _continue_metrics(path: Path, history: list, writer) -> None:
    """A resumed training's metrics.jsonl (and TensorBoard) start with the committed
    epochs of the earlier runs, so the curves hold the whole training, not only the last
    process's epochs. Lines of this run directory beyond the committed epochs (an epoch
    killed after its line) are dropped: that epoch is recomputed."""
    if not history:  # a fresh training appends to what the directory holds
        return
    old = {}
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
                old[rec["epoch"]] = rec
            except (json.JSONDecodeError, KeyError, TypeError):
                continue  # a line cut by a kill
    lines = [json.dumps({**h, **{k: v for k, v in old.get(h["epoch"], {}).items()
                                 if k not in h}}) for h in history]
    write_text_atomic(path, "".join(line + "\n" for line in lines))
    if writer is not None:
        for h in history:
            if h["epoch"] not in old:  # not yet in this run directory's event files
                for k in ("train_loss", "val_loss", "samples_per_s"):
                    writer.add_scalar(k, h[k], h["epoch"])
        writer.flush()


def _tensorboard(run_dir: Path):
    try:
        from tensorboardX import SummaryWriter
    except ImportError:  # optional: metrics.jsonl has the same numbers
        return None
    return SummaryWriter(str(run_dir / "tensorboard"))



def load_model(path):
    """Loads a trained model directory without Hydra.

    Returns ``LoadedModel(params, cfg, n_nodes, dt, step, rollout, velocity, meta)``;
    ``params`` holds the best-validation weights and the normalisation statistics.
    """
    root = Path(path).expanduser()
    meta = read_meta(root)
    norm = read_norm(root)
    cfg, n_nodes, dt = ModelConfig(**meta["model"]), meta["n_nodes"], meta["dt"]  # checked
    if norm.n_cond != len(cfg.condition):
        raise CheckpointError(f"{root / 'norm.json'}: statistics of {norm.n_cond} cable "
                              f"parameters, its model.condition={list(cfg.condition)}")
    net_like = init_params(cfg, n_nodes, norm, jax.random.PRNGKey(0))["net"]
    net = Checkpoints(root).restore_best_net(net_like)
    velocity, step, rollout = make_dynamics(cfg, n_nodes, dt, dim=norm.dim)
    return LoadedModel({"net": net, "norm": norm}, cfg, n_nodes, dt, step, rollout, velocity, meta)



"""The ANN surrogate of seeds 003 (II-C.2) and 004 (II-E): [extended state, action] → next state.

One hidden layer of 13 tanh units, mean squared error, Adam (the papers used Keras; this is torch).
Inputs and outputs are z-scored with the training data's statistics, which are saved with the weights;
the numpy forward pass folds them into the weights so a batch of rollouts costs two matrix products.

What the network's output is (`SurrogateConfig.target`): the papers' Eq. 4 literally, the next state
("absolute"), or the increment s_{n+1} − s_n added to the present state ("increment", the default).
Both are trained on the same data with the same loss; both give s_{n+1}. They differ in what a small
network gets wrong: the absolute form has to reproduce φ (spread over 130°) through 13 tanh units,
and its one-step error, tiny against that spread, is a bias towards the data's mean angle that adds up
over a rollout: large movements shrink. The increment form's error is a share of the movement itself.
`rollout` and `rollout_error` measure this where PPO meets it, open loop over the training horizon.

File format (msgpack, arrays as `spinal.policies.arrays` maps, nothing pickled):
`{"format": "spinal-fes-surrogate", "version": 2, "inputs": [names], "outputs": [names],
"target": "increment" | "absolute", "w1": (8, 13), "b1": (13,), "w2": (13, 3), "b2": (3,), "in_mean",
"in_std", "out_mean", "out_std", "config": {SurrogateConfig}, "heldout_mse": {name: float},
"heldout_mse_scaled": {name: float}, "data_sha256": hex}`; `w1`/`w2` act on the z-scored data
(x_scaled @ w1 + b1), `out_mean`/`out_std` scale what the network outputs (the increment or the next
state). Version 1 files (no "target") are the absolute form.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import msgpack
import numpy as np

from spinal.policies.arrays import decode_array, encode_array
from spinal.policies.bundle import atomic_write

FORMAT = "spinal-fes-surrogate"
VERSION = 2
TARGETS = ("increment", "absolute")
STATE = ("phi_deg", "phidot_deg_s", "phiddot_deg_s2")
HISTORY = ("h1", "h2", "h1_prime", "h2_prime")
INPUTS: tuple[str, ...] = (*STATE, *HISTORY, "action")
OUTPUTS: tuple[str, ...] = STATE


def extended_state(
    phi: np.ndarray,
    phidot: np.ndarray,
    phiddot: np.ndarray,
    actions: np.ndarray,
    episode: int | None = None,
) -> np.ndarray:
    """s_n = [φ, φ̇, φ̈, h¹, h², h′¹, h′²] per sample, shape (N, 7), h and h′ as seed 004's Eq. 8–9 write them.

    h^ch_n = Σ_{c≤n} a_c when a_n = ch, else h^ch_{n−1}; h′^ch_n = Σ_{c≤n} a_c when a_n = ch, else 0. The
    sum is over the action values themselves (1 biceps, 2 triceps), as the equations say. It restarts every
    `episode` samples (None: once, at sample 0), so data acquired in episodes and rollouts of that length
    see the same range of h.
    """
    a = np.asarray(actions, dtype=np.int64)
    out = np.zeros((a.shape[0], 7))
    out[:, 0], out[:, 1], out[:, 2] = phi, phidot, phiddot
    history = np.zeros((1, 4))
    running = np.zeros(1)
    for n in range(a.shape[0]):
        if episode is not None and n % episode == 0:
            history[:] = 0.0
            running[:] = 0.0
        update_history(history, running, a[n : n + 1])
        out[n, 3:] = history[0]
    return out


def update_history(history: np.ndarray, running: np.ndarray, action: np.ndarray) -> None:
    """Advance h¹, h², h′¹, h′² (columns of `history`, one row per episode) by the actions a_n, in place.

    `running` holds Σ_{c<n} a_c per row and becomes Σ_{c≤n} a_c; the batched form the environments step.
    """
    running += action
    for k, ch in enumerate((1, 2)):
        fires = action == ch
        history[:, k] = np.where(fires, running, history[:, k])
        history[:, 2 + k] = np.where(fires, running, 0.0)


def transitions(
    states: np.ndarray, actions: np.ndarray, episode: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The training set of seed 004 II-E: X[n] = [s_n, a_n] (N × 8), Y[n] = [φ, φ̇, φ̈]_{n+1} (N × 3).

    `states` holds N + 1 rows of [φ, φ̇, φ̈]; `actions` the N actions taken between them.
    """
    states = np.asarray(states, dtype=np.float64)
    actions = np.asarray(actions, dtype=np.int64)
    if states.shape != (actions.shape[0] + 1, 3):
        raise ValueError(f"need N + 1 = {actions.shape[0] + 1} states of 3 for N actions, got {states.shape}")
    ext = extended_state(states[:-1, 0], states[:-1, 1], states[:-1, 2], actions, episode)
    return np.column_stack([ext, actions.astype(np.float64)]), states[1:].copy()


@dataclass(frozen=True)
class SurrogateConfig:
    """Training hyperparameters; the layer sizes are the papers'. The `rollout_*` ones are the open-loop
    refinement of `fit_surrogate` (beyond the papers, which fit one step only); `train_surrogate`, the
    one-step fit, does not use them."""

    hidden: int = 13
    target: Literal["increment", "absolute"] = "increment"
    learning_rate: float = 1e-2
    epochs: int = 60
    batch_size: int = 512
    holdout: float = 0.2
    rollout_epochs: int = 100
    rollout_learning_rate: float = 1e-3
    rollout_batch: int = 32
    rollout_weights: tuple[float, float, float] = (1.0, 0.1, 0.0)
    seed: int = 0


@dataclass
class Surrogate:
    """Weights on z-scored data plus the scaling; `predict` works on physical units, batched."""

    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray
    in_mean: np.ndarray
    in_std: np.ndarray
    out_mean: np.ndarray
    out_std: np.ndarray
    target: str = "increment"
    config: dict[str, Any] = field(default_factory=dict)
    heldout_mse: dict[str, float] = field(default_factory=dict)
    heldout_mse_scaled: dict[str, float] = field(default_factory=dict)
    heldout_rollout: dict[str, Any] = field(default_factory=dict)
    data_sha256: str = ""

    def __post_init__(self) -> None:
        if self.target not in TARGETS:
            raise ValueError(f"surrogate target {self.target!r} is not one of {TARGETS}")
        # Fold the scaling into the weights: y = tanh(x W1' + b1') W2' + b2' on physical units.
        self._w1 = self.w1 / self.in_std[:, None]
        self._b1 = self.b1 - (self.in_mean / self.in_std) @ self.w1
        self._w2 = self.w2 * self.out_std[None, :]
        self._b2 = self.b2 * self.out_std + self.out_mean
        self._increment = self.target == "increment"

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Next states (N, 3) for inputs (N, 8) in physical units."""
        out = np.tanh(x @ self._w1 + self._b1) @ self._w2 + self._b2
        if self._increment:
            out += x[:, : len(STATE)]
        return out

    def to_bytes(self) -> bytes:
        arrays = ("w1", "b1", "w2", "b2", "in_mean", "in_std", "out_mean", "out_std")
        doc: dict[str, Any] = {
            "format": FORMAT,
            "version": VERSION,
            "inputs": list(INPUTS),
            "outputs": list(OUTPUTS),
            "target": self.target,
        }
        doc.update({k: encode_array(np.asarray(getattr(self, k), dtype=np.float64)) for k in arrays})
        doc.update(
            config=self.config,
            heldout_mse=self.heldout_mse,
            heldout_mse_scaled=self.heldout_mse_scaled,
            heldout_rollout=self.heldout_rollout,
            data_sha256=self.data_sha256,
        )
        return msgpack.packb(doc, use_bin_type=True)

    @staticmethod
    def from_bytes(data: bytes) -> Surrogate:
        doc = msgpack.unpackb(data, raw=False)
        if not isinstance(doc, dict) or doc.get("format") != FORMAT or doc.get("version") not in (1, VERSION):
            raise ValueError(f"not a {FORMAT} version 1 or {VERSION} file")
        if tuple(doc.get("inputs", ())) != INPUTS or tuple(doc.get("outputs", ())) != OUTPUTS:
            raise ValueError(
                f"surrogate signals {doc.get('inputs')} → {doc.get('outputs')} are not {INPUTS} → {OUTPUTS}"
            )
        arrays = {
            k: decode_array(doc.get(k), k)
            for k in ("w1", "b1", "w2", "b2", "in_mean", "in_std", "out_mean", "out_std")
        }
        return Surrogate(
            **arrays,
            target=str(doc.get("target", "absolute")),
            config=dict(doc.get("config", {})),
            heldout_mse={str(k): float(v) for k, v in dict(doc.get("heldout_mse", {})).items()},
            heldout_mse_scaled={str(k): float(v) for k, v in dict(doc.get("heldout_mse_scaled", {})).items()},
            heldout_rollout=dict(doc.get("heldout_rollout", {})),
            data_sha256=str(doc.get("data_sha256", "")),
        )

    def save(self, path: Path | str) -> None:
        atomic_write(path, self.to_bytes())

    @staticmethod
    def load(path: Path | str) -> Surrogate:
        return Surrogate.from_bytes(Path(path).read_bytes())


def data_hash(x: np.ndarray, y: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in (x, y):
        h.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
    return h.hexdigest()


def train_surrogate(x: np.ndarray, y: np.ndarray, config: SurrogateConfig = SurrogateConfig()) -> Surrogate:
    """The papers' one-step fit: on the first (1 − holdout) of the samples in time order; the MSE per
    output scored on the rest."""
    from spinal.tools.train.threads import single_thread

    x, y = _checked(x, y)
    split = round(x.shape[0] * (1.0 - config.holdout))
    with single_thread():
        return _train(x[:split], y[:split], x[split:], y[split:], config, data_hash(x, y))


def fit_surrogate(
    states: np.ndarray, codes: np.ndarray, config: SurrogateConfig = SurrogateConfig()
) -> Surrogate:
    """Repetitions in, surrogate out: the one-step fit on the first (1 − holdout) of the repetitions,
    then (`rollout_epochs` > 0) the open-loop refinement on the same ones, and on the held-out rest the
    one-step MSE and the open-loop error over the whole repetition (`rollout_error`).

    `states` (repetitions, T + 1, 3) and `codes` (repetitions, T), each repetition from rest with
    h = h′ = 0, as the acquisition records them and the environments run them. The refinement minimises
    the error of the surrogate's own rollout from each repetition's start under its recorded actions
    (the output-error fit of system identification, where the one-step fit is the equation-error one):
    Σ_t Σ_k w_k² (ŝ_k(t) − s_k(t))², w = `rollout_weights` per [φ, φ̇, φ̈] in physical units, through
    the same clipped transition the environments step, by Adam over minibatches of repetitions.
    """
    from spinal.tools.train.threads import single_thread

    states = np.asarray(states, dtype=np.float64)
    codes = np.asarray(codes, dtype=np.int64)
    if states.ndim != 3 or codes.ndim != 2 or states.shape != (codes.shape[0], codes.shape[1] + 1, 3):
        raise ValueError(f"need states (R, T + 1, 3) and codes (R, T), got {states.shape} and {codes.shape}")
    n_train = round(codes.shape[0] * (1.0 - config.holdout))
    if config.holdout > 0.0 and codes.shape[0] > 1:
        n_train = min(n_train, codes.shape[0] - 1)  # at least one repetition held out
    pairs = [transitions(s, a) for s, a in zip(states, codes, strict=True)]
    x = np.concatenate([p[0] for p in pairs])
    y = np.concatenate([p[1] for p in pairs])
    split = n_train * codes.shape[1]
    with single_thread():
        model = _train(x[:split], y[:split], x[split:], y[split:], config, data_hash(x, y))
        if config.rollout_epochs > 0:
            model = _refine(model, states[:n_train], codes[:n_train], config)
            _score(model, y[:split], x[split:], y[split:])
    if n_train < codes.shape[0]:
        model.heldout_rollout = rollout_error(model, states[n_train:], codes[n_train:])
    return model


# The box every predicted state is clipped into (the environments' observation space too): [φ, φ̇, φ̈].
ANGLE_RANGE_DEG = (50.0, 180.0)
VELOCITY_LIMIT = 1000.0
ACCELERATION_LIMIT = 20000.0
STATE_LOW = np.array([ANGLE_RANGE_DEG[0], -VELOCITY_LIMIT, -ACCELERATION_LIMIT])
STATE_HIGH = np.array([ANGLE_RANGE_DEG[1], VELOCITY_LIMIT, ACCELERATION_LIMIT])


def next_states(
    model: Surrogate,
    state: np.ndarray,
    history: np.ndarray,
    running: np.ndarray,
    action: np.ndarray,
    inputs: np.ndarray,
) -> np.ndarray:
    """s_{n+1} = f_w(s_n, a_n) for a batch, h and h′ advanced by a_n first (Eq. 8–9 include a_n), clipped
    into the state box: the environments' transition. `history` and `running` advance in place; `inputs`
    (n, 8) is scratch."""
    update_history(history, running, action)
    inputs[:, :3] = state
    inputs[:, 3:7] = history
    inputs[:, 7] = action
    return np.clip(model.predict(inputs), STATE_LOW, STATE_HIGH)


def open_loop(model: Surrogate, start: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """The environments' transition, open loop: from each start state (n, 3) with h = h′ = 0, the
    actions (n, T) applied in turn, no brake and no delay. Returns the states (n, T + 1, 3), start first."""
    start = np.asarray(start, dtype=np.float64)
    actions = np.asarray(actions, dtype=np.int64)
    if actions.ndim != 2 or start.shape != (actions.shape[0], 3):
        raise ValueError(f"need start (n, 3) and actions (n, T), got {start.shape} and {actions.shape}")
    n, steps = actions.shape
    history, running, inputs = np.zeros((n, 4)), np.zeros(n), np.zeros((n, 8))
    out = np.empty((n, steps + 1, 3))
    out[:, 0] = state = start.copy()
    for t in range(steps):
        state = next_states(model, state, history, running, actions[:, t], inputs)
        out[:, t + 1] = state
    return out


def rollout_error(model: Surrogate, states: np.ndarray, codes: np.ndarray) -> dict[str, Any]:
    """The surrogate open loop against recorded repetitions: from each one's first state with its actions
    (the environments' transition, `open_loop`), the RMSE of φ and φ̇ over every tick after the
    start, the mean signed error at the last tick, and the mean displacement (last − first angle) of the
    rig and of the surrogate."""
    states = np.asarray(states, dtype=np.float64)
    pred = open_loop(model, states[:, 0], codes)
    err = pred[:, 1:] - states[:, 1:]
    return {
        "repetitions": int(states.shape[0]),
        "horizon": int(codes.shape[1]),
        "phi_rmse_deg": float(np.sqrt((err[..., 0] ** 2).mean())),
        "phidot_rmse_deg_s": float(np.sqrt((err[..., 1] ** 2).mean())),
        "final_error_mean_deg": float(err[:, -1, 0].mean()),
        "displacement_rig_deg": float((states[:, -1, 0] - states[:, 0, 0]).mean()),
        "displacement_surrogate_deg": float((pred[:, -1, 0] - pred[:, 0, 0]).mean()),
    }


def _checked(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != len(INPUTS) or y.shape != (x.shape[0], len(OUTPUTS)):
        raise ValueError(f"need X (N, {len(INPUTS)}) and Y (N, {len(OUTPUTS)}), got {x.shape} and {y.shape}")
    return x, y


def _train(
    xt: np.ndarray, yt: np.ndarray, xv: np.ndarray, yv: np.ndarray, config: SurrogateConfig, sha256: str
) -> Surrogate:
    import torch

    if config.target not in TARGETS:
        raise ValueError(f"surrogate target {config.target!r} is not one of {TARGETS}")
    # What the network learns: the next state, or its change from the present one.
    out = yt - xt[:, : len(STATE)] if config.target == "increment" else yt
    in_mean, in_std = xt.mean(0), np.maximum(xt.std(0), 1e-8)
    out_mean, out_std = out.mean(0), np.maximum(out.std(0), 1e-8)

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        net = torch.nn.Sequential(
            torch.nn.Linear(len(INPUTS), config.hidden),
            torch.nn.Tanh(),
            torch.nn.Linear(config.hidden, len(OUTPUTS)),
        ).double()
    gen = torch.Generator().manual_seed(config.seed)
    xs = torch.from_numpy((xt - in_mean) / in_std)
    ys = torch.from_numpy((out - out_mean) / out_std)
    opt = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
    loss_fn = torch.nn.MSELoss()
    for _ in range(config.epochs):
        order = torch.randperm(xs.shape[0], generator=gen)
        for start in range(0, xs.shape[0], config.batch_size):
            idx = order[start : start + config.batch_size]
            opt.zero_grad(set_to_none=True)
            loss_fn(net(xs[idx]), ys[idx]).backward()
            opt.step()

    lin1, lin2 = net[0], net[2]
    model = Surrogate(
        w1=lin1.weight.detach().numpy().T.copy(),
        b1=lin1.bias.detach().numpy().copy(),
        w2=lin2.weight.detach().numpy().T.copy(),
        b2=lin2.bias.detach().numpy().copy(),
        in_mean=in_mean,
        in_std=in_std,
        out_mean=out_mean,
        out_std=out_std,
        target=config.target,
        config={k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()},  # as stored
        data_sha256=sha256,
    )
    _score(model, yt, xv, yv)
    return model


def _score(model: Surrogate, yt: np.ndarray, xv: np.ndarray, yv: np.ndarray) -> None:
    """The held-out one-step MSE per output on the next state, also scaled by the next state's spread in
    the training data (in either form, so both forms and the papers' figure are on one scale)."""
    if not xv.shape[0]:
        return
    mse = ((model.predict(xv) - yv) ** 2).mean(0)
    spread = np.maximum(yt.std(0), 1e-8)
    model.heldout_mse = {k: float(v) for k, v in zip(OUTPUTS, mse, strict=True)}
    model.heldout_mse_scaled = {k: float(v) for k, v in zip(OUTPUTS, mse / spread**2, strict=True)}


def _refine(model: Surrogate, states: np.ndarray, codes: np.ndarray, config: SurrogateConfig) -> Surrogate:
    """The open-loop refinement of `fit_surrogate`, from the one-step fit's weights (the scaling is kept)."""
    import torch

    n, steps = codes.shape
    history = np.zeros((steps, n, 4))  # h, h′ after each action: they depend on the actions only
    h, running = np.zeros((n, 4)), np.zeros(n)
    for t in range(steps):
        update_history(h, running, codes[:, t])
        history[t] = h
    inputs = torch.from_numpy(np.concatenate([history, codes.T[..., None].astype(np.float64)], axis=2))
    target = torch.from_numpy(np.ascontiguousarray(states.transpose(1, 0, 2)))  # (T + 1, n, 3)
    weights = torch.tensor(config.rollout_weights, dtype=torch.float64)
    in_mean, in_std = torch.from_numpy(model.in_mean), torch.from_numpy(model.in_std)
    out_mean, out_std = torch.from_numpy(model.out_mean), torch.from_numpy(model.out_std)
    low, high = torch.from_numpy(STATE_LOW), torch.from_numpy(STATE_HIGH)
    params = [torch.tensor(getattr(model, k), requires_grad=True) for k in ("w1", "b1", "w2", "b2")]
    w1, b1, w2, b2 = params
    increment = model.target == "increment"
    opt = torch.optim.Adam(params, lr=config.rollout_learning_rate)
    gen = torch.Generator().manual_seed(config.seed)
    for _ in range(config.rollout_epochs):
        order = torch.randperm(n, generator=gen)
        for start in range(0, n, config.rollout_batch):
            idx = order[start : start + config.rollout_batch]
            s = target[0, idx]
            loss = torch.zeros((), dtype=torch.float64)
            for t in range(steps):
                x = torch.cat([s, inputs[t, idx]], dim=1)
                out = (torch.tanh(((x - in_mean) / in_std) @ w1 + b1) @ w2 + b2) * out_std + out_mean
                s = torch.minimum(torch.maximum(s + out if increment else out, low), high)
                loss = loss + (((s - target[t + 1, idx]) * weights) ** 2).sum(1).mean()
            opt.zero_grad(set_to_none=True)
            (loss / steps).backward()
            opt.step()
    w1_, b1_, w2_, b2_ = (p.detach().numpy().copy() for p in params)
    return Surrogate(
        w1=w1_,
        b1=b1_,
        w2=w2_,
        b2=b2_,
        in_mean=model.in_mean,
        in_std=model.in_std,
        out_mean=model.out_mean,
        out_std=model.out_std,
        target=model.target,
        config=model.config,
        data_sha256=model.data_sha256,
    )

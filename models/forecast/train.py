"""Train the people forecast of shared/forecast.py on the simulator's crowds.

    python -m models.forecast.train      # ~9 minutes on one core; writes models/forecast/{forecast.npz,metrics.json}

Data: the campus and lab crowds (services/sim/crowd.py, ORCA with the worlds' groups), walked
without robots for `--steps` steps of 0.1 s on each of `--seeds` seeds; the last seed is held out.
A sample is one person at one step who is moving (0.3 m/s or more, the shield's movers): the last
`history` positions in, the next `horizon` out, both in the person's own frame (shared.forecast).
Inputs get 3 cm of noise, as the laser tracker's positions have.

Model: an MLP to K paths and their probabilities, trained as a mixture of hypotheses: each sample
pulls only its closest path (the winner takes all) and the probabilities learn which one that is.
Metrics on the held-out seed, against keeping the velocity: the error of the closest path at the
end (minFDE), and how often no likely path ends within 0.5 m (misses).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import torch
from torch import nn

from services.sim.vec_env import VecEnv, VecEnvConfig
from shared.forecast import Forecaster, features, heading_frame

OUT = Path(__file__).resolve().parent


def walk(world: str, seed: int, steps: int) -> np.ndarray:
    """(steps, N, 2) positions of a world's crowd, every 0.1 s, no robots among them."""
    env = VecEnv(VecEnvConfig(scenario=world, num_robots=1, robots_per_scene=1))
    env.reset(seed=seed)
    crowd = env.scenes[0].crowd
    out = np.empty((steps, crowd.n, 2))
    for t in range(steps):
        crowd.step(None)
        out[t] = crowd.pos
    return out


def samples(traj: np.ndarray, history: int, horizon: int, dt: float, min_speed: float = 0.3, every: int = 2):
    """(histories (S, history, 2), futures (S, horizon, 2)) of the movers in traj (T, N, 2)."""
    T = traj.shape[0]
    hs, fs = [], []
    for t in range(history - 1, T - horizon, every):
        h = traj[t - history + 1:t + 1].transpose(1, 0, 2)  # (N, history, 2)
        speed = np.linalg.norm(h[:, -1] - h[:, -2], axis=1) / dt
        m = speed >= min_speed
        hs.append(h[m])
        fs.append(traj[t + 1:t + 1 + horizon, m].transpose(1, 0, 2))
    return np.concatenate(hs), np.concatenate(fs)


def to_frame(hist: np.ndarray, fut: np.ndarray) -> np.ndarray:
    """The futures (S, H, 2) in each mover's frame."""
    origin, R = heading_frame(hist)
    return np.einsum("sij,shj->shi", R, fut - origin[:, None])


class Net(nn.Module):
    def __init__(self, n_in: int, k: int, horizon: int, width: int):
        super().__init__()
        self.k, self.h = k, horizon
        self.layers = nn.Sequential(nn.Linear(n_in, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU(),
                                    nn.Linear(width, k + k * horizon * 2))

    def forward(self, x):
        y = self.layers(x)
        return y[:, :self.k], y[:, self.k:].reshape(-1, self.k, self.h, 2)


def metrics(fc: Forecaster, hist: np.ndarray, fut: np.ndarray, min_prob: float) -> dict:
    paths, prob = fc.predict(hist)
    end = np.linalg.norm(paths[:, :, -1] - fut[:, None, -1], axis=-1)  # (S, K)
    likely = prob >= min_prob
    cv = hist[:, -1] + (hist[:, -1] - hist[:, -2]) * fut.shape[1]  # kept at its last velocity
    cv_end = np.linalg.norm(cv - fut[:, -1], axis=-1)
    return {"samples": len(hist), "min_fde": float(end.min(1).mean()),
            "miss_rate": float((np.where(likely, end, np.inf).min(1) > 0.5).mean()),
            "likely_paths": float(likely.sum(1).mean()),
            "cv_fde": float(cv_end.mean()), "cv_miss_rate": float((cv_end > 0.5).mean())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=9, help="seeds per world; the last one is held out")
    ap.add_argument("--steps", type=int, default=12000, help="0.1 s steps per world and seed")
    ap.add_argument("--history", type=int, default=11)
    ap.add_argument("--horizon", type=int, default=25, help="steps ahead (the shield looks 2.5 s)")
    ap.add_argument("--modes", type=int, default=4)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--noise", type=float, default=0.03, help="m of input noise")
    ap.add_argument("--min-prob", type=float, default=0.1, help="a path counts as likely from this probability")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    torch.manual_seed(0)
    torch.set_num_threads(1)
    t0 = time.time()
    data = {"train": [], "test": []}
    for world in ("campus", "lab"):
        for seed in range(args.seeds):
            h, f = samples(walk(world, 1000 + seed, args.steps), args.history, args.horizon, 0.1)
            data["test" if seed == args.seeds - 1 else "train"].append((h, f))
    (h_tr, f_tr), (h_te, f_te) = ((np.concatenate([a for a, _ in v]), np.concatenate([b for _, b in v]))
                                  for v in (data["train"], data["test"]))
    print(f"{len(h_tr)} training and {len(h_te)} test samples in {time.time() - t0:.0f} s", flush=True)
    rng = np.random.default_rng(0)
    net = Net(2 * (args.history - 1), args.modes, args.horizon, args.width)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    n_batches = len(h_tr) // 1024
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, args.epochs * n_batches)
    for epoch in range(args.epochs):
        order = rng.permutation(len(h_tr))
        total = 0.0
        for b in range(n_batches):
            idx = order[b * 1024:(b + 1) * 1024]
            noisy = h_tr[idx] + rng.normal(0.0, args.noise, h_tr[idx].shape)
            x = torch.as_tensor(features(noisy), dtype=torch.float32)
            y = torch.as_tensor(to_frame(noisy, f_tr[idx]), dtype=torch.float32)
            logits, paths = net(x)
            err = (paths - y[:, None]).norm(dim=-1).mean(-1)  # (B, K) mean distance along each path
            best = err.argmin(1)
            loss = err.gather(1, best[:, None]).mean() + nn.functional.cross_entropy(logits, best)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item()
        print(f"epoch {epoch + 1}: loss {total / n_batches:.4f} ({time.time() - t0:.0f} s)", flush=True)
    layers = [m for m in net.layers if isinstance(m, nn.Linear)]
    params = {f"w{i}": m.weight.detach().numpy() for i, m in enumerate(layers)}
    params.update({f"b{i}": m.bias.detach().numpy() for i, m in enumerate(layers)})
    params.update(n_layers=np.array(len(layers)), modes=np.array(args.modes), horizon=np.array(args.horizon),
                  history=np.array(args.history), dt=np.array(0.1), min_prob=np.array(args.min_prob))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    np.savez(out / "forecast.npz", **params)
    fc = Forecaster.load(out / "forecast.npz")
    m = metrics(fc, h_te, f_te, args.min_prob)
    m.update(train_seconds=time.time() - t0, args=vars(args))
    (out / "metrics.json").write_text(json.dumps(m, indent=1))
    print(json.dumps(m, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

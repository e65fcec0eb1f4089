"""PPO collision-avoidance policy (Long et al. 2018), one readable CleanRL-style recipe.

    python -m models.policy.train_ppo                 # train from scratch (`just train-policy`)
    python -m models.policy.train_ppo --resume        # continue from the latest checkpoint in runs/policy
    nice -n 10 python -m models.policy.train_ppo ...  # what to use on a shared machine

Why CleanRL style and not stable-baselines3: the things this task needs are all outside SB3's
defaults - frame stacking that survives per-robot auto-resets, a shared actor/critic trunk with a
state-independent log-std and sigmoid/tanh-squashed means, a two-stage curriculum that swaps the
environment mid-run, and checkpoints that carry the curves and the reward normaliser so `--resume`
continues the same curves. Written out here it is one file, one dependency (torch) and no wrappers.

Network (Long et al. 2018): three stacked 512-beam scans -> Conv1d(3, 32, 5, stride 2) ->
Conv1d(32, 32, 3, stride 2) -> FC 256, concat [goal distance, goal angle, v, w] -> FC 128 ->
v mean = v_max * sigmoid, w mean = w_max * tanh, log-std a free parameter; the critic is a linear
head on the same 128 features (DESIGN.md: sharing the trunk helped in a short budget; --no-shared-trunk
gives the critic a trunk of its own). Parameter sharing: every robot of every scene is one env index
of the batch. Reward: Long et al. (services.sim.vec_env.long2018_reward), scaled by a running std
of the discounted return. Stage 1: random scenes (boxes and cylinders, 4 robots each); stage 2: a mix
of circle crossing with 5 and 10 people (most of them blind to the robot, CrowdNav's protocol),
robots on a circle, random scenes, campus and lab.

Fine-tunes from the committed policy can hold it to its own behaviour with --anchor CHECKPOINT: a
behaviour-cloning term on the rollout's states keeps the action means near the frozen checkpoint's on
every scene but those in --anchor-free (by default the robots circle, the one left to learn).
With --shield every robot drives behind the laser safety shield (shared/shield.py), as the onboard
process runs the policy: the shield is part of the environment, so PPO learns from the policy's own
sampled actions and the states the shield's replacements lead to; --shield-penalty charges each step
the shield had to replace the action, and the anchor leaves those steps free.
With --teacher SCENES the shield is a teacher instead (DAgger): the robots drive alone, on their own
sampled actions, while a shield watches those scenes' robots; wherever it would veto the policy's mean
action, a behaviour-cloning term pulls the mean towards the shield's replacement, so that the network
learns to see coming what the shield's tracker and 2.5 s check see coming.

Each checkpoint (every --checkpoint-every seconds, under runs/policy/) also rewrites the exported
numpy policy models/policy/policy.npz (see shared/policy.py) and models/policy/curves.png.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch
from torch import nn

from services.sim.laser import LaserConfig
from services.sim.vec_env import VecEnv, VecEnvConfig, laser_shield
from shared.policy import ObservationBuilder, ObsLayout, Policy

ROOT = Path(__file__).resolve().parents[2]


@dataclass
class Args:
    seed: int = 0
    total_steps: int = 14_400_000  # environment steps (robot-steps); stop with Ctrl-C, resume later
    stage1_steps: int = 1_000_000  # stage 1 (random static scenes) until here, then stage 2
    stage1: str = "random:32"  # scenario[:robots], comma-separated; circle_crossingN = N people
    # stage 2 mix. Until 2.5 M steps: random:8, circle_crossing5/10:4 each, -blind 4 each, robots_circle:8,
    # campus:4, lab:4; to 4.0 M: blind crowds 8 each, campus and lab 4 each; since then (campus and lab
    # guided along routes, as on the robot) the mix below
    stage2: str = ("random:4,circle_crossing5:2,circle_crossing10:2,circle_crossing5-blind:6,circle_crossing10-blind:6,"
                   "robots_circle:8,campus:6,lab:6")
    max_episode_steps: int = 400  # 40 s at 10 Hz
    # campus/lab: steer at a carrot this far down the shortest path, as the onboard planners feed the
    # policy (from 3.6 M steps on; before, the robots there were shown their far goals directly)
    route_lookahead: float = 2.5
    # CrowdNav-style discomfort penalty (VecEnvConfig.discomfort_*): weight per metre inside dist of a
    # person or another robot, per step; 0 is Long et al.'s reward alone
    discomfort_weight: float = 0.0
    discomfort_dist: float = 0.3
    # closing-in penalty (VecEnvConfig.approach_*): weight per metre the gap to the nearest person or
    # robot shrinks while it is under dist; 0 is off
    approach_weight: float = 0.0
    approach_dist: float = 1.0
    # robots_circle in rounds (VecEnvConfig.circle_rounds), as eval-policy runs it: all robots start
    # together and a robot that is done waits parked; its parked steps are left out of the PPO update
    circle_rounds: bool = False
    # the laser's field of view in degrees (Long et al.: 180). Resuming a checkpoint trained with
    # another one widens its first layer (widen_fov) and starts a fresh optimiser
    laser_fov: float = 180.0
    # behaviour anchor: a frozen checkpoint whose action means the policy is held to, as a
    # behaviour-cloning term anchor_coef * 0.5 * |(mean - anchor mean) / anchor std|^2 on the rollout's
    # own states, for every scene but those in anchor_free - so a fine-tune learns those scenes without
    # forgetting the others ("" is off)
    anchor: str = ""
    anchor_coef: float = 1.0
    anchor_free: str = "robots_circle"  # comma-separated scene labels (as in by_scenario) left free
    # anchor_near_goal: in those free scenes too, the anchor holds where the goal is nearer than this (m),
    # so a teacher's far-goal lessons leave the committed turns onto near goals alone (0 is off)
    anchor_near_goal: float = 0.0
    # drive behind the laser safety shield (shared.shield), as onboard; the reward loses shield_penalty
    # each step the shield replaced the policy's action, and those steps are free of the anchor (its
    # action there is the one the shield vetoed)
    shield: bool = False
    shield_penalty: float = 0.0
    # the shield as a teacher on these scenes (comma-separated labels, "" is off): where it would replace
    # the policy's mean action, teacher_coef * 0.5 * |(mean - its action) / std|^2 (averaged over those
    # steps, as the anchor's term) pulls the mean there; those steps are free of the anchor.
    # teacher_all_round: the teacher also reads the rear laser (shield-360), which the policy never sees
    teacher: str = ""
    teacher_coef: float = 1.0
    teacher_all_round: bool = False
    # teacher_speed_only: teach the linear velocity only (the label keeps the policy's angular velocity)
    teacher_speed_only: bool = False
    # teacher_min_goal: teach only where the goal is at least this far (m): near goals, the navigator's
    # 1.2 m waypoints among them, keep the policy's own turns (twenty-third session)
    teacher_min_goal: float = 0.0
    # PPO
    n_steps: int = 128  # rollout length per robot; batch = n_steps * robots
    epochs: int = 3
    minibatch: int = 1024
    lr: float = 3e-4  # DESIGN.md: Long's 5e-5 barely moves in a short budget
    # linear decay from lr at --anneal-from steps to lr_final at --total-steps (lr_final = lr: constant);
    # the run behind the committed policy: constant to 9.52 M steps, then down to 3e-5 at 14.4 M
    lr_final: float = 3e-5
    anneal_from: int = 9_523_200
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float = 0.03  # stop an update's epochs early past this
    log_std_init: tuple = (-1.2, -0.8)  # std = exp(.) * (v_max, w_max): 0.21 m/s, 0.81 rad/s
    shared_trunk: bool = True
    norm_reward: bool = True
    # bookkeeping
    threads: int = 1
    run_dir: str = "runs/policy"
    export: str = "models/policy/policy.npz"
    curves: str = "models/policy/curves.png"
    checkpoint_every: float = 300.0  # seconds
    keep_checkpoints: int = 5
    log_every: int = 1  # updates
    resume: bool = False
    # --resume with no checkpoint in --run-dir starts from this one (a session's committed run)
    resume_from: str = "models/policy/checkpoint.pt"


# -- network ------------------------------------------------------------------------------------
class Trunk(nn.Module):
    def __init__(self, beams: int = 512, frames: int = 3, n_other: int = 4):
        super().__init__()
        self.conv1 = nn.Conv1d(frames, 32, 5, stride=2)
        self.conv2 = nn.Conv1d(32, 32, 3, stride=2)
        L = ((beams - 5) // 2 + 1 - 3) // 2 + 1
        self.fc1 = nn.Linear(32 * L, 256)
        self.fc2 = nn.Linear(256 + n_other, 128)

    def forward(self, scan, other):
        x = torch.relu(self.conv1(scan))
        x = torch.relu(self.conv2(x))
        x = torch.relu(self.fc1(x.flatten(1)))
        return torch.relu(self.fc2(torch.cat([x, other], 1)))


class ActorCritic(nn.Module):
    def __init__(self, layout: ObsLayout, shared_trunk: bool = True, log_std_init=(-1.2, -0.8)):
        super().__init__()
        self.layout = layout
        self.trunk = Trunk(layout.beams, layout.frames)
        self.mu = nn.Linear(128, 2)
        self.log_std = nn.Parameter(torch.tensor(log_std_init, dtype=torch.float32))
        self.critic = None if shared_trunk else Trunk(layout.beams, layout.frames)
        self.value = nn.Linear(128, 1)
        nn.init.orthogonal_(self.mu.weight, 0.01)
        nn.init.zeros_(self.mu.bias)
        nn.init.orthogonal_(self.value.weight, 1.0)
        self.register_buffer("scale", torch.tensor([layout.v_max, layout.w_max], dtype=torch.float32))

    def mean(self, h):
        m = self.mu(h)
        return torch.stack([torch.sigmoid(m[:, 0]), torch.tanh(m[:, 1])], 1) * self.scale

    def forward(self, scan, other):
        """(action mean (B, 2), std (2,), value (B,))."""
        h = self.trunk(scan, other)
        hv = h if self.critic is None else self.critic(scan, other)
        return self.mean(h), torch.exp(self.log_std) * self.scale, self.value(hv).squeeze(1)

    def act_mean(self, scan, other):
        return self.mean(self.trunk(scan, other))


def export_policy(model: ActorCritic, path, meta: dict | None = None) -> Policy:
    """The actor as a numpy Policy (shared/policy.py), saved to path."""
    t = model.trunk
    params = {
        "conv1.weight": t.conv1.weight, "conv1.bias": t.conv1.bias,
        "conv2.weight": t.conv2.weight, "conv2.bias": t.conv2.bias,
        "fc1.weight": t.fc1.weight, "fc1.bias": t.fc1.bias,
        "fc2.weight": t.fc2.weight, "fc2.bias": t.fc2.bias,
        "mu.weight": model.mu.weight, "mu.bias": model.mu.bias, "log_std": model.log_std,
    }
    pol = Policy({k: v.detach().cpu().numpy() for k, v in params.items()}, model.layout, meta or {})
    if path is not None:
        pol.save(path)
    return pol


# -- environments -------------------------------------------------------------------------------
CROWD_SCENES = ("circle_crossing", "playground")  # their mix names carry the people count: circle_crossing10


def parse_mix(spec: str) -> list[tuple[str, int, int, bool]]:
    """'random:8,circle_crossing10-blind:4' -> [(scenario, robots, people, blind)]; -blind: people ignore the robot
    (a playground's children always do)."""
    out = []
    for part in spec.split(","):
        name, _, n = part.strip().partition(":")
        blind = name.endswith("-blind")
        name = name.removesuffix("-blind")
        people = 5
        for crowded in CROWD_SCENES:
            if name.startswith(crowded) and name != crowded:
                people = int(name[len(crowded):])
                name = crowded
        out.append((name, int(n or 16), people, blind))
    return out


class MixEnv:
    """Several VecEnvs side by side as one batch of robots (every robot shares the policy)."""

    def __init__(self, spec: str, seed: int, max_steps: int, route_lookahead: float | None = None,
                 options: dict | None = None, laser: LaserConfig = LaserConfig()):
        """options: VecEnvConfig fields for every scene: reward terms on top of Long et al.'s (discomfort_*,
        approach_*), circle_rounds."""
        self.envs, self.labels = [], []
        for k, (sc, n, people, blind) in enumerate(parse_mix(spec)):
            env = VecEnv(VecEnvConfig(scenario=sc, num_robots=n, people=people, max_steps=max_steps,
                                      people_see_robot=not blind, route_lookahead=route_lookahead,
                                      laser=laser, **(options or {})))
            self.envs.append(env)
            label = (f"{sc}{people}" if sc in CROWD_SCENES else sc) + ("-blind" if blind else "")
            self.labels += [label] * n
        self.seed = seed
        self.num_envs = len(self.labels)
        self.cfg = self.envs[0].config

    def reset(self):
        obs = [e.reset(seed=self.seed * 1000 + k) for k, e in enumerate(self.envs)]
        self.obs = {key: np.concatenate([o[key] for o in obs]) for key in obs[0]}
        return self.obs

    def step(self, actions):
        out, i0 = [], 0
        for e in self.envs:
            out.append(e.step(actions[i0:i0 + e.num_envs]))
            i0 += e.num_envs
        self.obs = {key: np.concatenate([o[0][key] for o in out]) for key in out[0][0]}  # the latest, raw
        cat = lambda j: np.concatenate([o[j] for o in out])
        infos = [inf for o in out for inf in o[4]]
        return self.obs, cat(1), cat(2), cat(3), infos

    def shield(self, n: int | None = None, all_round: bool = False):
        """The laser safety shield (services.sim.vec_env.laser_shield) for n robots (None: every robot);
        all_round: it reads rear_scans() after the front scan."""
        return laser_shield(self.cfg, self.num_envs if n is None else n, all_round=all_round)

    def rear_scans(self) -> np.ndarray:
        """(N, beams - 2) each robot's view behind it (VecEnv.rear_scans)."""
        return np.concatenate([e.rear_scans() for e in self.envs])

    @property
    def poses(self) -> np.ndarray:
        """(N, 3) robot poses x, y, yaw: the odometry the shield tracks movers in."""
        return np.concatenate([e.poses for e in self.envs])

    @property
    def parked(self) -> np.ndarray:
        """(N,) robots waiting, done, for their circle's round to end (circle_rounds)."""
        return np.concatenate([e.parked for e in self.envs])

    @property
    def restarted(self) -> np.ndarray:
        """(N,) robots whose new episode began at the last step without a done (a new round)."""
        return np.concatenate([e.restarted for e in self.envs])


class RunningStd:
    """Std of the discounted return (SB3 VecNormalize's reward scaling)."""

    def __init__(self):
        self.mean, self.var, self.count = 0.0, 1.0, 1e-4

    def update(self, x: np.ndarray):
        bm, bv, bc = float(x.mean()), float(x.var()), x.size
        d = bm - self.mean
        tot = self.count + bc
        self.mean += d * bc / tot
        self.var = (self.var * self.count + bv * bc + d * d * self.count * bc / tot) / tot
        self.count = tot

    def state(self):
        return {"mean": self.mean, "var": self.var, "count": self.count}


def widen_fov(state_dict: dict, layout: ObsLayout, old_fov: float) -> dict:
    """A warm start for a wider laser: the same network, its FC 256 weights resampled along the beam axis.

    The convolutions are local and keep their weights; fc1's weight for each conv2 position moves to
    the position that now looks in the same direction, scaled by new_fov / old_fov (as many fewer
    positions cover an object), and the directions the old laser never saw start at zero, so the
    widened network first acts as the narrow one did and then learns what the new beams show."""
    sd = dict(state_dict)
    for prefix in ("trunk.", "critic."):
        key = prefix + "fc1.weight"
        if key not in sd:
            continue
        w = sd[key].numpy()
        n_out, L = w.shape[0], w.shape[1] // 32
        w = w.reshape(n_out, 32, L)
        # conv2 position j is centred on beam 4j + 4 (two stride-2 convs, kernels 5 and 3)
        centre = 4 * np.arange(L) + 4
        angle = layout.beam_angles()[centre]
        old = dataclasses.replace(layout, fov=old_fov).beam_angles()
        j = (np.interp(angle, old, np.arange(len(old)), left=-1e9, right=1e9) - 4) / 4  # fractional old position
        inside = (j >= 0) & (j <= L - 1)
        j = np.clip(j, 0, L - 1)
        lo = np.floor(j).astype(int)
        hi = np.minimum(lo + 1, L - 1)
        f = (j - lo)[None, None]
        new = (w[:, :, lo] * (1 - f) + w[:, :, hi] * f) * (layout.fov / old_fov)
        new[:, :, ~inside] = 0.0  # directions the old laser never saw
        sd[key] = torch.from_numpy(np.ascontiguousarray(new.reshape(n_out, 32 * L), np.float32))
    return sd


# -- checkpoints and curves ---------------------------------------------------------------------
def latest_checkpoint(run_dir, fallback: str | Path | None = None) -> Path | None:
    """The run's newest checkpoint, else `fallback` (a committed one, so training spans sessions)."""
    cks = sorted(Path(run_dir).glob("ckpt_*.pt"))
    if cks:
        return cks[-1]
    fb = Path(fallback) if fallback else None
    if fb is not None and not fb.is_absolute():
        fb = ROOT / fb
    return fb if fb is not None and fb.exists() else None


def plot_curves(history: list[dict], path, stage1_steps: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not history:
        return
    s = np.array([h["step"] for h in history]) / 1e6
    fig, ax = plt.subplots(1, 4, figsize=(20, 4))
    for key, lab in (("success", "success"), ("collision", "collision"), ("timeout", "timeout")):
        ax[0].plot(s, [h[key] for h in history], label=lab)
    ax[0].set_ylim(0, 1)
    ax[0].set_title("training episodes (last 400, stochastic actions)")
    ax[0].legend()
    labels = sorted({k for h in history for k in h.get("by_scenario", {})})
    for lab in labels:
        pts = [(x, h["by_scenario"][lab]) for x, h in zip(s, history) if lab in h.get("by_scenario", {})]
        ax[1].plot(*zip(*pts), label=lab, lw=1)
    ax[1].set_ylim(0, 1)
    ax[1].set_title("success per scenario (last 200 of each)")
    ax[1].legend(fontsize=7)
    ax[2].plot(s, [h["return"] for h in history])
    ax[2].set_title("mean episode return (Long et al. reward)")
    ax[3].plot(s, [h["steps_per_s"] for h in history])
    ax[3].set_title("environment steps / s (shared 2-core machine)")
    for a in ax:
        a.set_xlabel("environment steps (millions)")
        if s[-1] * 1e6 > stage1_steps:
            a.axvline(stage1_steps / 1e6, color="k", ls=":", lw=1)
        a.grid(alpha=0.3)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def save_checkpoint(args, model, opt, state, tag=None) -> Path:
    run_dir = Path(args.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / f"ckpt_{state['step']:010d}.pt"
    tmp = path.with_suffix(".tmp")
    torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "state": state,
                "args": dataclasses.asdict(args), "layout": dataclasses.asdict(model.layout)}, tmp)
    tmp.replace(path)
    for old in sorted(run_dir.glob("ckpt_*.pt"))[:-args.keep_checkpoints]:
        old.unlink()
    meta = {"step": state["step"], "train_seconds": state["seconds"], "stage": state["stage"],
            "checkpoint": str(path), "recipe": "models/policy/train_ppo.py"}
    if args.export:
        export_policy(model, args.export, meta)
    if args.curves:
        plot_curves(state["history"], args.curves, args.stage1_steps)
    with open(run_dir / "history.json", "w") as f:
        json.dump(state["history"], f)
    return path


def learning_rate(args: Args, step: int) -> float:
    span = args.total_steps - args.anneal_from
    f = min(max((step - args.anneal_from) / span, 0.0), 1.0) if span > 0 else 0.0
    return args.lr + f * (args.lr_final - args.lr)


# -- training -----------------------------------------------------------------------------------
def train(args: Args, log=print) -> dict:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    layout = ObsLayout(fov=math.radians(args.laser_fov))
    model = ActorCritic(layout, args.shared_trunk, tuple(args.log_std_init))
    opt = torch.optim.Adam(model.parameters(), lr=args.lr, eps=1e-5)
    state = {"step": 0, "update": 0, "seconds": 0.0, "history": [], "stage": 1, "ret_rms": RunningStd().state()}
    if args.resume:
        ck = latest_checkpoint(args.run_dir, args.resume_from)
        if ck is None:
            log(f"--resume: no checkpoint in {args.run_dir}, starting fresh")
        else:
            blob = torch.load(ck, weights_only=False)
            state = blob["state"]
            old_fov = blob.get("layout", {}).get("fov", math.pi)
            if abs(old_fov - layout.fov) > 1e-6:
                model.load_state_dict(widen_fov(blob["model"], layout, old_fov))
                state.setdefault("fov_changes", []).append({"step": state["step"], "from_deg": math.degrees(old_fov),
                                                           "to_deg": args.laser_fov})
                log(f"widened {ck} from a {math.degrees(old_fov):.0f} to a {args.laser_fov:.0f} deg laser "
                    f"at step {state['step']:,} (fresh optimiser)")
            else:
                model.load_state_dict(blob["model"])
                opt.load_state_dict(blob["opt"])
            log(f"resumed from {ck} at step {state['step']:,} ({state['seconds'] / 60:.1f} min trained)")
    ret_rms = RunningStd()
    ret_rms.mean, ret_rms.var, ret_rms.count = (state["ret_rms"][k] for k in ("mean", "var", "count"))

    def make_env(stage):
        spec = args.stage1 if stage == 1 else args.stage2
        env = MixEnv(spec, args.seed + 7919 * state["update"] + stage, args.max_episode_steps, args.route_lookahead,
                     {k: getattr(args, k) for k in ("discomfort_weight", "discomfort_dist", "approach_weight", "approach_dist",
                                                    "circle_rounds")},
                     LaserConfig(fov=layout.fov))
        o = env.reset()
        b = ObservationBuilder(env.num_envs, layout)
        return env, b, b.reset(o["scan"], o["goal"], o["vel"])

    anchor = None
    if args.anchor:
        anchor = ActorCritic(layout, args.shared_trunk)
        anchor.load_state_dict(torch.load(args.anchor, weights_only=False)["model"])
        anchor.requires_grad_(False)
        log(f"anchored to {args.anchor} (coef {args.anchor_coef:g}) on every scene but {args.anchor_free}")
    try:
        _loop(args, model, opt, state, ret_rms, make_env, log, rng, anchor)
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: keep what was learnt since the last checkpoint
        if state["update"] > 0:
            state["ret_rms"] = ret_rms.state()
            log(f"interrupted: checkpoint {save_checkpoint(args, model, opt, state)}; continue with --resume")
        raise
    path = save_checkpoint(args, model, opt, state)
    log(f"done: {state['step']:,} steps in {state['seconds'] / 60:.1f} min; checkpoint {path}")
    return {"state": state, "checkpoint": path, "model": model}


def minibatches(n: int, size: int, rng: np.random.Generator) -> list[torch.Tensor]:
    """A shuffle of range(n) cut into minibatches of about `size` (never a tiny remainder: a minibatch of
    one step has no advantage std, and its NaN once ended a run)."""
    return list(torch.from_numpy(rng.permutation(n)).tensor_split(max(1, round(n / size))))


def anchor_held(labels: list[str], anchor_free: str, shielded: np.ndarray, near: np.ndarray | None = None) -> np.ndarray:
    """(T, N) the rollout steps the anchor holds: those of robots whose scene is not in anchor_free
    (comma-separated labels), and any step with a near goal (near, (T, N)), except where the shield
    replaced the action (shielded, (T, N))."""
    free = set(anchor_free.split(","))
    held = np.array([lab not in free for lab in labels])[None]
    if near is not None:
        held = held | near
    return held & ~shielded


def cloning_gap(mean: torch.Tensor, target: torch.Tensor, std: torch.Tensor, held: torch.Tensor) -> torch.Tensor:
    """The behaviour-cloning term of the anchor and the teacher: 0.5 |(mean - target) / std|^2 averaged over
    the steps held (a 0/1 weight per step; 0 if none is)."""
    gap = 0.5 * (((mean - target) / std) ** 2).sum(1)
    return (gap * held).sum() / held.sum().clamp(min=1.0)


class Teacher:
    """The laser shield watching some robots drive alone (--teacher): it tracks their scans and says, each
    step, which action it would put in place of the policy's mean action."""

    def __init__(self, env: MixEnv, scenes: str, all_round: bool, speed_only: bool = False, min_goal: float = 0.0):
        self.idx = np.nonzero(np.isin(env.labels, scenes.split(",")))[0]
        self.all_round, self.speed_only, self.min_goal = all_round, speed_only, min_goal
        self.shield = env.shield(len(self.idx), all_round)

    def label(self, env: MixEnv, mean: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) the action each robot is taught (its mean where the shield lets it pass, and for robots
        it does not watch) and (N,) where that differs from the mean."""
        i = self.idx
        scans = env.obs["scan"][i]
        if self.all_round:
            scans = np.concatenate([scans, env.rear_scans()[i]], 1)
        self.shield.observe(scans, env.poses[i], env.cfg.dt)
        label = mean.astype(np.float64)
        label[i] = self.shield.filter(label[i], env.obs["vel"][i])
        if self.speed_only:
            label[:, 1] = mean[:, 1]
        near = env.obs["goal"][:, 0] < self.min_goal
        label[near] = mean[near]
        return label, (label != mean).any(1)

    def reset(self, done: np.ndarray) -> None:
        self.shield.reset(done[self.idx])


def make_teacher(env: MixEnv, args: Args) -> Teacher | None:
    if not args.teacher:
        return None
    return Teacher(env, args.teacher, args.teacher_all_round, args.teacher_speed_only, args.teacher_min_goal)


def _loop(args, model, opt, state, ret_rms, make_env, log, rng, anchor: ActorCritic | None = None):
    layout = model.layout
    stage = 1 if state["step"] < args.stage1_steps else 2
    env, builder, obs = make_env(stage)
    shield = env.shield() if args.shield else None
    teacher = make_teacher(env, args)
    N, T = env.num_envs, args.n_steps
    log(f"stage {stage}: {N} robots ({args.stage1 if stage == 1 else args.stage2}), batch {N * T}")
    recent = deque(maxlen=400)
    by_label: dict[str, deque] = {}
    disc_ret = np.zeros(N)
    t_start, t_ck, seconds0 = time.time(), time.time(), state["seconds"]
    t_log, step_log = time.time(), state["step"]
    env_time = learn_time = 0.0
    restarted = state["update"] > 0

    while state["step"] < args.total_steps:
        if stage == 1 and state["step"] >= args.stage1_steps:
            stage = state["stage"] = 2
            env, builder, obs = make_env(stage)
            shield = env.shield() if args.shield else None
            teacher = make_teacher(env, args)
            N = env.num_envs
            disc_ret = np.zeros(N)
            recent.clear()
            by_label.clear()
            restarted = True
            log(f"stage 2 at step {state['step']:,}: {N} robots ({args.stage2}), batch {N * T}")
        state["stage"] = stage
        for g in opt.param_groups:  # the schedule, not the checkpoint's optimiser, sets the rate
            g["lr"] = learning_rate(args, state["step"])
        b_scan = np.zeros((T, N, layout.frames, layout.beams), np.float32)
        b_other = np.zeros((T, N, 4), np.float32)
        b_act = np.zeros((T, N, 2), np.float32)
        b_logp = np.zeros((T, N), np.float32)
        b_val = np.zeros((T + 1, N), np.float32)
        b_rew = np.zeros((T, N), np.float32)
        b_done = np.zeros((T, N), np.float32)
        b_alive = np.ones((T, N), bool)  # False: a parked robot's step, which its actions cannot change
        b_shielded = np.zeros((T, N), bool)  # the shield replaced the policy's action
        b_taught = np.zeros((T, N), bool)  # the teacher would have replaced the policy's mean action
        b_label = np.zeros((T, N, 2), np.float32)  # and with this one
        b_near = np.zeros((T, N), bool)  # the goal is within anchor_near_goal
        t0 = time.time()
        for t in range(T):
            with torch.no_grad():
                sc, ot = torch.from_numpy(obs["scan"]), torch.from_numpy(obs["other"])
                mean, std, val = model(sc, ot)
                act = mean + std * torch.randn_like(mean)
                logp = torch.distributions.Normal(mean, std).log_prob(act).sum(1)
            b_scan[t], b_other[t] = obs["scan"], obs["other"]
            b_act[t], b_logp[t], b_val[t] = act.numpy(), logp.numpy(), val.numpy()
            a = act.numpy().astype(np.float64)
            b_alive[t] = alive = ~env.parked
            b_near[t] = env.obs["goal"][:, 0] < args.anchor_near_goal
            if teacher is not None:
                b_label[t], b_taught[t] = teacher.label(env, mean.numpy())
            if shield is not None:  # part of the environment: PPO learns from the sampled action a
                shield.observe(env.obs["scan"], env.poses, env.cfg.dt)
                executed = shield.filter(a, env.obs["vel"])
                b_shielded[t] = (executed != a).any(1)
                a = executed
            o, rew, term, trunc, infos = env.step(a)
            done = term | trunc
            rew = rew.astype(np.float64) - args.shield_penalty * b_shielded[t]
            if shield is not None:
                shield.reset(done | env.restarted)
            if teacher is not None:
                teacher.reset(done | env.restarted)
            if args.norm_reward:
                disc_ret = disc_ret * args.gamma + rew
                ret_rms.update(disc_ret[alive])
                rew = np.clip(rew / np.sqrt(ret_rms.var + 1e-8), -10, 10)
                disc_ret[done] = 0.0
            tr = np.nonzero(trunc & ~term)[0]
            if len(tr):  # bootstrap truncated episodes from their terminal observation
                term_o = {k: np.stack([infos[i]["terminal_observation"][k] for i in tr]) for k in ("scan", "goal", "vel")}
                tb = ObservationBuilder(len(tr), layout)
                tb.stack[:] = builder.stack[tr]
                tobs = tb.step(term_o["scan"], term_o["goal"], term_o["vel"])
                with torch.no_grad():
                    _, _, tv = model(torch.from_numpy(tobs["scan"]), torch.from_numpy(tobs["other"]))
                rew[tr] += args.gamma * tv.numpy()
            b_rew[t], b_done[t] = rew, done
            obs = builder.step(o["scan"], o["goal"], o["vel"], done | env.restarted)
            for i in np.nonzero(done)[0]:
                inf = infos[i]
                res = (float(inf["is_success"]), float(inf["collided"]), float(inf["TimeLimit.truncated"]),
                       inf["episode"]["r"], inf["episode"]["l"])
                recent.append(res)
                by_label.setdefault(env.labels[i], deque(maxlen=200)).append(res)
        with torch.no_grad():
            b_val[T] = model(torch.from_numpy(obs["scan"]), torch.from_numpy(obs["other"]))[2].numpy()
        # GAE
        adv = np.zeros((T, N), np.float32)
        last = np.zeros(N, np.float32)
        for t in reversed(range(T)):
            nonterm = 1.0 - b_done[t]
            delta = b_rew[t] + args.gamma * b_val[t + 1] * nonterm - b_val[t]
            last = delta + args.gamma * args.gae_lambda * nonterm * last
            adv[t] = last
        ret = adv + b_val[:T]
        t1 = time.time()
        env_time += t1 - t0
        # PPO update, on the steps where the robot was in the scene (parked steps end no GAE chain that
        # matters: the arrival before them is a done, and the round's restart starts a fresh one)
        keep = np.nonzero(b_alive.reshape(T * N))[0]
        B = len(keep)
        f_scan = torch.from_numpy(b_scan.reshape(T * N, layout.frames, layout.beams)[keep])
        f_other = torch.from_numpy(b_other.reshape(T * N, 4)[keep])
        f_act, f_logp = torch.from_numpy(b_act.reshape(T * N, 2)[keep]), torch.from_numpy(b_logp.reshape(T * N)[keep])
        f_adv, f_ret = torch.from_numpy(adv.reshape(T * N)[keep]), torch.from_numpy(ret.reshape(T * N)[keep])
        if anchor is not None:
            held = anchor_held(env.labels, args.anchor_free, b_shielded | b_taught, b_near).reshape(T * N)[keep]
            f_held = torch.from_numpy(held.astype(np.float32))
            with torch.no_grad():
                f_ref = torch.cat([anchor.act_mean(sc, ot) for sc, ot in zip(f_scan.split(2048), f_other.split(2048))])
                ref_std = torch.exp(anchor.log_std) * anchor.scale
        f_taught = torch.from_numpy(b_taught.reshape(T * N)[keep].astype(np.float32))
        f_label = torch.from_numpy(b_label.reshape(T * N, 2)[keep])
        stats = {"pg": 0.0, "vf": 0.0, "kl": 0.0, "clipfrac": 0.0, "anchor": 0.0, "teacher": 0.0, "n": 0}
        stop = False
        for _ in range(args.epochs):
            for mb in minibatches(B, args.minibatch, rng):
                mean, std, val = model(f_scan[mb], f_other[mb])
                dist = torch.distributions.Normal(mean, std)
                logp = dist.log_prob(f_act[mb]).sum(1)
                ratio = torch.exp(logp - f_logp[mb])
                a = f_adv[mb]
                a = (a - a.mean()) / (a.std() + 1e-8)
                pg = torch.max(-a * ratio, -a * ratio.clamp(1 - args.clip, 1 + args.clip)).mean()
                vf = 0.5 * ((val - f_ret[mb]) ** 2).mean()
                ent = dist.entropy().sum(1).mean()
                loss = pg + args.vf_coef * vf - args.ent_coef * ent
                if anchor is not None:
                    bc = cloning_gap(mean, f_ref[mb], ref_std, f_held[mb])
                    loss = loss + args.anchor_coef * bc
                    stats["anchor"] += float(bc.detach())
                if teacher is not None:
                    bc = cloning_gap(mean, f_label[mb], std.detach(), f_taught[mb])
                    loss = loss + args.teacher_coef * bc
                    stats["teacher"] += float(bc.detach())
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(model.parameters(), args.max_grad_norm)
                opt.step()
                with torch.no_grad():
                    kl = float(((ratio - 1) - torch.log(ratio)).mean())
                    stats["pg"] += float(pg)
                    stats["vf"] += float(vf)
                    stats["kl"] += kl
                    stats["clipfrac"] += float(((ratio - 1).abs() > args.clip).float().mean())
                    stats["n"] += 1
                if args.target_kl and kl > 1.5 * args.target_kl:
                    stop = True
                    break
            if stop:
                break
        learn_time += time.time() - t1
        state["step"] += T * N
        state["learnt_frac"] = B / (T * N)  # below 1 while robots wait parked (circle_rounds)
        state["shielded_frac"] = float(b_shielded[b_alive].mean())
        state["taught_frac"] = float(b_taught[b_alive].mean())
        state["update"] += 1
        now = time.time()
        state["seconds"] = seconds0 + now - t_start
        state["ret_rms"] = ret_rms.state()
        # after a resume or the stage switch the statistics restart: skip the first, noisy points
        if recent and (len(recent) >= 100 or not restarted) and state["update"] % args.log_every == 0:
            r = np.array(recent)
            sps = (state["step"] - step_log) / max(now - t_log, 1e-9)
            t_log, step_log = now, state["step"]
            n = max(stats["n"], 1)
            h = {"step": state["step"], "minutes": state["seconds"] / 60, "stage": stage,
                 "success": float(r[:, 0].mean()), "collision": float(r[:, 1].mean()),
                 "timeout": float(r[:, 2].mean()), "return": float(r[:, 3].mean()), "length": float(r[:, 4].mean()),
                 "steps_per_s": sps, "env_frac": env_time / max(env_time + learn_time, 1e-9),
                 "lr": opt.param_groups[0]["lr"], "learnt_frac": state["learnt_frac"],
                 "shielded_frac": state["shielded_frac"], "taught_frac": state["taught_frac"],
                 "kl": stats["kl"] / n, "vf_loss": stats["vf"] / n, "clipfrac": stats["clipfrac"] / n,
                 "anchor": stats["anchor"] / n, "teacher": stats["teacher"] / n,
                 "std": [float(x) for x in (torch.exp(model.log_std) * model.scale).detach()],
                 "by_scenario": {k: float(np.mean([e[0] for e in d])) for k, d in sorted(by_label.items())}}
            state["history"].append(h)
            per = " ".join(f"{k}={v:.2f}" for k, v in h["by_scenario"].items())
            log(f"[{h['minutes']:6.1f} min] step {state['step']:>10,} stage {stage} | success {h['success']:.2f} "
                f"coll {h['collision']:.2f} timeout {h['timeout']:.2f} return {h['return']:6.2f} | {sps:5.0f} steps/s "
                f"(env {h['env_frac']:.0%}) lr {h['lr']:.1e} kl {h['kl']:.4f} anchor {h['anchor']:.4f} teacher {h['teacher']:.3f} shielded {h['shielded_frac']:.3f} taught {h['taught_frac']:.3f} std {h['std'][0]:.2f},{h['std'][1]:.2f} | {per}")
        if now - t_ck >= args.checkpoint_every:
            path = save_checkpoint(args, model, opt, state)
            log(f"checkpoint {path} (+ {args.export}, {args.curves})")
            t_ck = now


def parse_args(argv=None) -> Args:
    p = argparse.ArgumentParser(prog="python -m models.policy.train_ppo", description=__doc__.split("\n\n")[0])
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("bool", bool):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default)
        elif f.name == "log_std_init":
            p.add_argument(flag, type=float, nargs=2, default=f.default)
        else:
            typ = {"int": int, "float": float, "str": str}.get(f.type if isinstance(f.type, str) else f.type.__name__, str)
            p.add_argument(flag, type=typ, default=f.default)
    return Args(**vars(p.parse_args(argv)))


def main(argv=None) -> int:
    import signal

    signal.signal(signal.SIGTERM, signal.default_int_handler)  # kill PID: save a checkpoint, then stop
    args = parse_args(argv)
    try:
        train(args, log=lambda s: print(s, flush=True))
    except KeyboardInterrupt:
        print("interrupted: resume with --resume", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())

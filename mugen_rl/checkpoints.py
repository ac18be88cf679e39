"""Checkpoints: read safely, sniffed by kind, and rebuilt as policies for inference.

Every file is read with ``torch.load(weights_only=True)`` on the CPU (`read_checkpoint_file`),
so a checkpoint from the internet cannot run code. A MuGen checkpoint (``format`` =
`CHECKPOINT_FORMAT`, written by `mugen_rl.runner.MuGenRunner.save`) restores a
`mugen_rl.algorithm.MuGen` (`load_policy` -> `LoadedPolicy`); an rsl-rl one (algo ``ppo``)
restores its actor (`RslRlLoadedPolicy`). Errors are one-line `CheckpointError`s.
"""

from __future__ import annotations

import glob
import os
import re
from dataclasses import dataclass

import torch
from torch import Tensor

from mugen_gym.observation_layout import TEACHER_FRAME_DIM, ObservationLayout
from mugen_gym.observations import projected_gravity
from mugen_gym.robot import JOINT_NAMES
from mugen_gym.rotations import quat_rotate_inv
from mugen_rl.config import FORMAT_VERSION

CHECKPOINT_FORMAT = f"mugen-checkpoint-{FORMAT_VERSION}"
ROLES = ("student", "teacher")


class CheckpointError(ValueError):
    """A checkpoint that does not exist or does not fit this runner."""



def read_checkpoint_file(path: str):
    """The object in a checkpoint file (``torch.load(weights_only=True)``, on the CPU), with
    clear errors; any format (MuGen's or rsl-rl's)."""
    if not os.path.isfile(path):
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file
        first = (str(e).strip().splitlines() or [""])[0]
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {first})") from None


def is_rsl_rl_checkpoint(ckpt) -> bool:
    """A checkpoint written by rsl-rl's OnPolicyRunner (algo "ppo")."""
    return isinstance(ckpt, dict) and {"actor_state_dict", "critic_state_dict", "iter"} <= set(ckpt)


def load_checkpoint(path: str) -> dict:
    """A MuGen checkpoint dict (``weights_only=True``, on the CPU), with clear errors."""
    return check_checkpoint(read_checkpoint_file(path), path)


def check_checkpoint(ckpt, path: str) -> dict:
    """`ckpt` (read from `path`) if it is a MuGen checkpoint, else a `CheckpointError`."""
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        if is_rsl_rl_checkpoint(ckpt):
            raise CheckpointError(f"{path}: an rsl-rl (algo 'ppo') checkpoint, not a MuGen one")
        got = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
        raise CheckpointError(f"{path}: not a MuGen checkpoint of format {CHECKPOINT_FORMAT!r} (got {got!r})")
    missing = [k for k in ("iter", "algorithm", "config", "obs_dims", "joint_names", "rng") if k not in ckpt]
    if missing:
        raise CheckpointError(f"{path}: a MuGen checkpoint without {', '.join(missing)}")
    it = ckpt["iter"]
    if not isinstance(it, int) or isinstance(it, bool) or it < 0:
        raise CheckpointError(f"{path}: 'iter' must be a non-negative integer, got {it!r}")
    if not isinstance(ckpt["config"], dict) or not isinstance(ckpt["algorithm"], dict):
        raise CheckpointError(f"{path}: 'config' and 'algorithm' must be dicts")
    return ckpt


#: curves.png panels of a MuGen run: (title, history keys, log scale)


def root_velocity_command(state) -> Tensor:
    """(..., 3) what a velocity command sets, of body states (..., B): the root's forward and
    leftward speed in its heading frame (m/s) and its yaw rate (rad/s)."""
    v = quat_rotate_inv(state.heading(), state.lin_vel[..., 0, :])
    return torch.stack([v[..., 0], v[..., 1], state.ang_vel[..., 0, 2]], dim=-1)


# ---------------------------------------------------------------------- a run's files
_CHECKPOINT_NAME = re.compile(r"model_(\d+)\.pt")


def checkpoint_index(path: str) -> int | None:
    """i of a ``model_<i>.pt`` file (MuGen's: iterations done; rsl-rl's: the last finished index), else None."""
    m = _CHECKPOINT_NAME.fullmatch(os.path.basename(path))
    return int(m.group(1)) if m else None


def run_checkpoints(run_dir: str, first: int = 0, last: int | None = None) -> list[str]:
    """The ``model_<i>.pt`` of `run_dir` with ``first <= i <= last`` (``last`` None: no bound),
    by iteration."""
    if not os.path.isdir(run_dir):
        raise CheckpointError(f"run directory not found: {run_dir}")
    found = {}
    for path in glob.glob(os.path.join(run_dir, "model_*.pt")):
        i = checkpoint_index(path)
        if i is not None and first <= i and (last is None or i <= last):
            found[i] = path
    return [found[i] for i in sorted(found)]


# ---------------------------------------------------------------------- policies
@dataclass
class LoadedPolicy:
    """The networks of a checkpoint, ready for inference (no env, no optimizer state).

    ``alg`` is the `mugen_rl.algorithm.MuGen` the checkpoint restores; ``role`` picks
    the acting policy (the student's or teacher's Polyak average, `MuGen.update_student_average`).
    `act` maps env observations to the deterministic action (the mean) and the code
    indices (VQ only); `generate` is the reference-free policy
    (code prior -> codebook -> student decoder, paper Sec. "Generation Ability").
    """

    path: str
    role: str
    alg: object
    config: dict
    obs_dims: dict
    iteration: int
    #: a `mugen_rl.networks.CodeTransitionPrior` that `generate` samples from when given the
    #: previous codes (`mugen_rl.code_transitions`; None: the checkpoint's own prior alone)
    transition_prior: object = None

    @property
    def policy(self):
        return self.alg.student_average if self.role == "student" else self.alg.teacher_average

    @property
    def state_dim(self) -> int:
        return (self.alg.student_dims if self.role == "student" else self.alg.teacher_dims)[0]

    @property
    def codebook(self):
        return self.alg.codebook

    @property
    def prior(self):
        return self.alg.prior

    @property
    def bottleneck(self) -> str:
        return self.config["policy"]["bottleneck"]

    @property
    def num_codes(self) -> int | None:
        return int(self.codebook.num_codes) if self.codebook is not None else None

    @property
    def student_history(self) -> int:
        return int(self.obs_dims["student_history"])

    @torch.no_grad()
    def act(self, obs: dict[str, Tensor]) -> tuple[Tensor, Tensor | None]:
        """(actions (N, 23), code indices (N,) or None) from the env's observation dict."""
        x = obs[self.role]
        out = self.policy(x[..., :self.state_dim], x[..., self.state_dim:])
        return out.mean, out.indices

    @torch.no_grad()
    def generate(self, student_obs: Tensor, deterministic: bool = False,
                 prev_codes: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Reference-free actions: k ~ prior(k | proprioception), zq = codebook[k], student
        decoder; the goal part of the observation is ignored. With a ``transition_prior`` and
        the previous step's codes `prev_codes`, k ~ p(k | proprioception, previous code)
        instead. Returns (actions, k)."""
        state = self._generation_state(student_obs)
        if self.transition_prior is not None and prev_codes is not None:
            k = self.transition_prior.sample(state, prev_codes, deterministic=deterministic)
        else:
            k = self.prior.sample(state, deterministic=deterministic)
        mean, _ = self.alg.student_average.decode(state, self.codebook.lookup(k))
        return mean, k

    @torch.no_grad()
    def steer(self, student_obs: Tensor, body_state, command: Tensor, candidates: int = 8,
              prev_codes: Tensor | None = None, lookahead: int = 1, upright_weight: float = 0.0
              ) -> tuple[Tensor, Tensor]:
        """Reference-free actions that follow a velocity command (N, 3): forward and leftward
        root speed in the heading frame (m/s) and yaw rate (rad/s). Beyond the paper, which
        generates without a command. The candidates are the prior's `candidates` most likely
        codes for each env (the ``transition_prior``'s given `prev_codes`, as `generate`). Each
        is held for `lookahead` steps through the world model from the simulator's `body_state`
        (a `mugen_gym.kinematics.BodyState` (N, B)), the student decoding it at each predicted
        state (`MuGen.student_frame` after the observed history); the candidate whose predicted
        root (v_x, v_y, yaw rate), averaged over those steps, is closest to the command
        (Euclidean), plus `upright_weight` times the predicted root's mean tilt (1 - cos of its
        angle to the vertical), is taken. One step of look-ahead can hardly tell the candidates
        apart (a code moves the next step's speed by ~0.02 m/s), a few steps can. Returns
        (actions, k) of the first step."""
        state = self._generation_state(student_obs)
        n, k = state.shape[0], min(candidates, self.num_codes)
        logits = self.transition_prior(state, prev_codes) if self.transition_prior is not None \
            and prev_codes is not None else self.prior(state)
        codes = logits.topk(k, dim=-1).indices  # (N, K)
        history = state.unsqueeze(1).expand(-1, k, -1).flatten(0, 1)
        latent = self.codebook.lookup(codes.flatten())
        s = body_state.map(lambda x: x.unsqueeze(1).expand(-1, k, *x.shape[1:]).flatten(0, 1))
        velocity, tilt = torch.zeros(n * k, 3, device=state.device), torch.zeros(n * k, device=state.device)
        first = None
        for t in range(lookahead):
            if t:  # the predicted state's frame after the history, the oldest frame out
                history = torch.cat([history[:, self.alg.student_frame_dim:], self.alg.student_frame(s)], -1)
            action, _ = self.alg.student_average.decode(history, latent)
            first = action if first is None else first
            s = self.alg.world_model(s, action)
            velocity += root_velocity_command(s)
            tilt += 1.0 + projected_gravity(s.quat[:, 0])[:, 2]  # 1 - cos(tilt): the unit gravity's z
        cost = (velocity / lookahead - command.repeat_interleave(k, 0)).norm(dim=-1) + upright_weight * tilt / lookahead
        best = cost.unflatten(0, (n, k)).argmin(-1)
        rows = torch.arange(n, device=best.device)
        return first.unflatten(0, (n, k))[rows, best], codes[rows, best]

    def _generation_state(self, student_obs: Tensor) -> Tensor:
        """The proprioceptive part of student observations, or a `CheckpointError` for a
        checkpoint without a code prior."""
        if self.prior is None or self.codebook is None:
            raise CheckpointError(f"{self.path}: reference-free generation needs a VQ checkpoint with a code "
                                  f"prior (this one has bottleneck {self.bottleneck!r})")
        return student_obs[..., :self.alg.student_dims[0]]

    def env_config(self, **overrides):
        """The checkpoint's `EnvConfig` (histories, control rate, ...), with overrides."""
        from mugen_gym.env_config import EnvConfig

        cfg = EnvConfig.from_dict(self.config["env"])
        for k, v in overrides.items():
            setattr(cfg, k, v)
        return cfg

    def describe(self) -> dict:
        return {"checkpoint": os.path.abspath(self.path), "role": self.role, "algo": self.config.get("algo"),
                "bottleneck": self.bottleneck, "num_codes": self.num_codes, "iteration": self.iteration,
                "task": self.config.get("task"), "motion_lib": self.config.get("motion_lib"),
                "student_history": self.student_history, "teacher_history": int(self.obs_dims["teacher_history"])}


@dataclass
class RslRlLoadedPolicy:
    """An rsl-rl (``algo: ppo``) checkpoint's actor, with `LoadedPolicy`'s interface.

    ``actor`` is rsl-rl's `MLPModel`, rebuilt from the run's ``config.json``
    (`mugen_rl.ppo.build_actor`); `act` gives its deterministic output (the Gaussian's mean)
    on the observation groups of ``ppo.obs_groups.actor`` (``student`` by default, so
    ``role`` is "student"). No prior: `generate` is an error; a codebook only where the actor
    is a fine-tuned MuGen student (`mugen_rl.finetune`). ``iteration`` is
    the number of finished iterations (rsl-rl's ``iter`` + 1), as for MuGen checkpoints.
    """

    path: str
    role: str
    actor: torch.nn.Module
    config: dict
    obs_dims: dict
    iteration: int
    alg: None = None
    codebook: None = None
    prior: None = None
    num_codes: None = None
    bottleneck: None = None

    @property
    def groups(self) -> list[str]:
        return list(self.config["ppo"]["obs_groups"]["actor"])

    @property
    def policy(self):
        return self.actor

    @property
    def student_history(self) -> int:
        return int(self.obs_dims["student_history"])

    @torch.no_grad()
    def act(self, obs: dict[str, Tensor]) -> tuple[Tensor, None]:
        return self.actor({g: obs[g] for g in self.groups}), None

    def generate(self, student_obs: Tensor, deterministic: bool = False):
        raise CheckpointError(f"{self.path}: reference-free generation needs a VQ checkpoint with a code prior "
                              f"(algo mugen); this one is algo 'ppo'")

    def steer(self, student_obs: Tensor, body_state, command: Tensor, candidates: int = 8,
              prev_codes: Tensor | None = None, lookahead: int = 1, upright_weight: float = 0.0):
        return self.generate(student_obs)  # the same error

    env_config = LoadedPolicy.env_config

    def describe(self) -> dict:
        return {"checkpoint": os.path.abspath(self.path), "role": self.role, "algo": "ppo", "bottleneck": None,
                "num_codes": None, "iteration": self.iteration, "rsl_rl_iter": self.iteration - 1,
                "task": self.config.get("task"), "motion_lib": self.config.get("motion_lib"),
                "student_history": self.student_history, "teacher_history": int(self.obs_dims["teacher_history"]),
                "actor_obs_groups": self.groups}


def load_rsl_rl_policy(path: str, role: str = "student") -> RslRlLoadedPolicy:
    """The actor of an rsl-rl (ppo) checkpoint for inference (see `RslRlLoadedPolicy`)."""
    from mugen_rl.ppo import build_actor, load_rsl_rl_checkpoint, obs_dims_of

    ckpt, cfg = load_rsl_rl_checkpoint(path)
    groups = list(cfg["ppo"]["obs_groups"]["actor"])
    if groups != [role]:
        raise CheckpointError(f"{path}: a ppo checkpoint has one policy, its actor on the {'+'.join(groups)} "
                              f"observation; --role {role} is not available (use --role {groups[0]})")
    actor = build_actor(cfg, ckpt["actor_state_dict"], path)
    loaded = RslRlLoadedPolicy(path, role, actor, cfg, obs_dims_of(cfg), int(ckpt["iter"]) + 1)
    network = cfg["ppo"]["actor"]["network_cfg"]
    if network is not None:  # a fine-tuned MuGen student (`mugen_rl.finetune`): its codebook
        loaded.bottleneck = network["bottleneck"]
        if network["bottleneck"] == "vq":
            loaded.codebook = actor.mlp.policy.bottleneck
            loaded.num_codes = int(loaded.codebook.num_codes)
    return loaded


def load_policy(path: str, role: str = "student", device: str | torch.device = "cpu"
                ) -> LoadedPolicy | RslRlLoadedPolicy:
    """Rebuild a checkpoint's networks for inference: `mugen_rl.algorithm.MuGen` (on `device`)
    from a MuGen checkpoint's config (algos mugen / mlp / vae), or rsl-rl's actor (on the CPU)
    from a ppo checkpoint (`load_rsl_rl_policy`), or a skill policy from a skills run's
    (`mugen_rl.skills.load_skill_policy`). Raises `CheckpointError` with a one-line
    message for a missing or unreadable file, another observation layout or joint set, or
    mismatched networks."""
    from mugen_rl.algorithm import MuGen

    if role not in ROLES:
        raise ValueError(f"role must be one of {', '.join(ROLES)}, got {role!r}")
    raw = read_checkpoint_file(path)
    if is_rsl_rl_checkpoint(raw):
        from mugen_rl.ppo import config_beside

        run_cfg = config_beside(path)
        if run_cfg["algo"] == "skills":  # a skill policy over a MuGen codebook (mugen_rl.skills)
            from mugen_rl.skills import load_skill_policy

            if role != "student":
                raise CheckpointError(f"{path}: a skill policy acts through its codebook checkpoint's student "
                                      f"decoder; --role {role} is not available")
            return load_skill_policy(path, raw, run_cfg)
        return load_rsl_rl_policy(path, role)
    ckpt = check_checkpoint(raw, path)
    try:
        cfg, dims = ckpt["config"], ckpt["obs_dims"]
        hs, ht, na = int(dims["student_history"]), int(dims["teacher_history"]), int(dims["actions"])
        student, teacher = int(dims["student"]), int(dims["teacher"])
        joints = list(ckpt["joint_names"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: checkpoint lacks its observation layout ({type(e).__name__}: {e})") from None
    if joints != list(JOINT_NAMES):
        raise CheckpointError(f"{path}: checkpoint made for other joints ({len(joints)} joints, "
                              f"first {joints[:2]}); this code drives the 23 G1 joints of mugen_gym.robot")
    try:
        layout = ObservationLayout(ht, hs, bool(dims.get("student_last_action", False)),
                                   tuple(dims.get("student_goal_lookahead", ())))
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: checkpoint's observation layout is not valid ({e})") from None
    want_s, want_t = layout.student_dim, layout.teacher_dim
    if student != want_s or teacher != want_t or na != len(JOINT_NAMES):
        raise CheckpointError(
            f"{path}: checkpoint made for another observation layout (student {student}, teacher {teacher}, "
            f"actions {na}); this code's layout with #HS={hs}, #HT={ht} gives student {want_s}, teacher {want_t}, "
            f"actions {len(JOINT_NAMES)} (frames {layout.student_frame_dim} / {TEACHER_FRAME_DIM}, "
            f"goal {layout.student_goal_dim})")
    try:
        from mugen_rl.config import deep_merge, default_config

        cfg = deep_merge(default_config(), cfg)  # keys added since the checkpoint get their defaults
        alg = MuGen(layout.teacher_dims, layout.student_dims, na, cfg, device=device)
        alg.load_state_dict(ckpt["algorithm"], load_optimizers=False)
    except (RuntimeError, ValueError, KeyError, TypeError) as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise CheckpointError(f"{path}: networks do not match the checkpoint's config: {first}") from None
    alg.eval_mode()
    return LoadedPolicy(path, role, alg, cfg, dict(dims), int(ckpt.get("iter", 0)))

"""A member's trained actor as its MLflow run keeps it: what is saved, and how it is read.

The recorder (the one MLflow writer) saves two actors per member, ``policy_final.pt``
(at its last episode) and ``policy_best.pt`` (at the greedy evaluation with the highest
``eval/return``; a tie keeps the earlier: :func:`is_new_best`), each a ``torch.save`` of
a flat mapping of plain tensors (:func:`encode`), with a JSON beside it
(``policy_final.json``, ``policy_best.json``: :func:`describe`) naming the algorithm,
widths, dimensions, the evaluation it came from and the config hash. A member of a
stacked population keeps its parameters in row k of the actor's flat ``[K, P]`` tensor
(``harness.training.ensemble``): that row is saved as it is (:func:`learner_snapshots`),
and loaded into a population of one it acts as member k did, bit for bit (members are
K-independent). A stable-baselines3 peer saves its actor's ``state_dict``
(:func:`peer_snapshots`). :func:`decode` reads a file with ``torch.load(weights_only=True)``:
no code is unpickled. Playing one back: ``harness.training.policy_replay``.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from harness.contract import POLICY_FORMAT

if TYPE_CHECKING:
    from harness.config import RunConfig
    from harness.training.algos import Learner

PEER_KEY = "sb3."  # the prefix of a peer actor's tensors (its own state_dict's names)


class PolicyError(ValueError):
    """A run, or its saved policy, that cannot be replayed (one line, for the CLI)."""


@dataclass(frozen=True)
class ActorSnapshot:
    """One member's actor as saved: its tensors and the dimensions it acts in."""

    tensors: dict[str, torch.Tensor]
    obs_dim: int
    act_dim: int


Snapshotter = Callable[[int], ActorSnapshot]
"""member index → that member's actor now (the recorder's hook)."""


def learner_snapshots(learner: Learner) -> Snapshotter:
    """Member k's row of the stacked actor, copied to the CPU exactly."""
    def snap(k: int) -> ActorSnapshot:
        row = learner.actor.flat[k].detach().to("cpu", copy=True)
        return ActorSnapshot({"actor": row}, learner.obs_dim, learner.act_dim)
    return snap


def peer_snapshots(model: Any) -> Snapshotter:
    """A stable-baselines3 model's actor (``model.actor.state_dict()``), on the CPU."""
    def snap(_k: int) -> ActorSnapshot:
        state = {PEER_KEY + n: t.detach().to("cpu", copy=True)
                 for n, t in model.actor.state_dict().items()}
        space = model.observation_space, model.action_space
        return ActorSnapshot(state, int(np.prod(space[0].shape)), int(np.prod(space[1].shape)))
    return snap


def is_new_best(evals: Sequence[dict[str, float]]) -> bool:
    """Whether the latest evaluation's return beats every earlier one's: the best policy
    is then this one (a tie keeps the earlier; a non-finite return is never best)."""
    last = evals[-1]["return"]
    return math.isfinite(last) and all(last > e["return"] for e in evals[:-1]
                                       if math.isfinite(e["return"]))


def encode(snapshot: ActorSnapshot) -> bytes:
    """The ``.pt`` bytes of a snapshot: ``torch.save`` of its tensor mapping."""
    buf = io.BytesIO()
    torch.save(snapshot.tensors, buf)
    return buf.getvalue()


def describe(config: RunConfig, which: str, snapshot: ActorSnapshot,
             evaluation: dict[str, float] | None) -> str:
    """The JSON saved beside ``policy_<which>.pt``: what the actor is and where it came
    from (``evaluation``: the greedy evaluation row it scored, episode included)."""
    ev = evaluation or {}

    def number(key: str) -> float | None:
        value = ev.get(key)
        return float(value) if value is not None and math.isfinite(value) else None

    return json.dumps({
        "format": POLICY_FORMAT, "policy": which, "algo": config.algo, "hidden": config.hidden,
        "obs_dim": snapshot.obs_dim, "act_dim": snapshot.act_dim,
        "tensors": {n: list(t.shape) for n, t in snapshot.tensors.items()},
        "eval_episode": int(ev["episode"]) if "episode" in ev else None,
        "eval_return": number("return"), "eval_reached_rate": number("reached_rate"),
        "eval_success_rate": number("success_rate"),
        "config_hash": config.config_hash()}, indent=1, sort_keys=True) + "\n"


def decode(data: bytes) -> dict[str, torch.Tensor]:
    """A saved policy's tensors, read without unpickling code, else :class:`PolicyError`."""
    try:
        state = torch.load(io.BytesIO(data), weights_only=True, map_location="cpu")
    except Exception as exc:  # noqa: BLE001 (whatever a damaged or hostile file raises)
        raise PolicyError(f"not a saved policy ({type(exc).__name__})") from None
    if not isinstance(state, dict) or not state or not all(
            isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()):
        raise PolicyError("not a saved policy (expected a mapping of names to tensors)")
    return state


class BestActors:
    """Each member's best actor so far (:func:`is_new_best`), kept by the recorder for the
    final evaluation; in memory (a stable-baselines3 peer's)."""

    def __init__(self) -> None:
        self._kept: dict[int, ActorSnapshot] = {}

    def keep(self, k: int, snap: ActorSnapshot) -> None:
        """Member ``k``'s best actor is now ``snap``."""
        self._kept[k] = snap

    def get(self, k: int) -> ActorSnapshot | None:
        """Member ``k``'s best actor, None before its first finite evaluation."""
        return self._kept.get(k)


class StackedBestActors(BestActors):
    """The best actors of a stacked population as rows of one ``[K, P]`` CPU tensor, so the
    population's checkpoint carries them (``Trainer.state_dict``'s ``best_actors``) and a
    resumed run's final evaluation still plays the actor it picked before the stop."""

    def __init__(self, learner: Learner) -> None:
        super().__init__()
        flat = learner.actor.flat
        self.rows = torch.zeros(tuple(flat.shape), dtype=flat.dtype)
        self.kept = torch.zeros(flat.shape[0], dtype=torch.bool)
        self.obs_dim, self.act_dim = learner.obs_dim, learner.act_dim

    def keep(self, k: int, snap: ActorSnapshot) -> None:
        """Member ``k``'s best actor is now ``snap`` (its row, as saved)."""
        self.rows[k].copy_(snap.tensors["actor"])
        self.kept[k] = True

    def get(self, k: int) -> ActorSnapshot | None:
        """Member ``k``'s best actor as a snapshot of its own, None before one was kept."""
        if not bool(self.kept[k]):
            return None
        return ActorSnapshot({"actor": self.rows[k].clone()}, self.obs_dim, self.act_dim)

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The rows and which of them hold an actor."""
        return {"rows": self.rows.clone(), "kept": self.kept.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`state_dict` (shapes checked by the checkpoint's structure check)."""
        self.rows.copy_(state["rows"])
        self.kept.copy_(state["kept"])


def learner_policy(config: RunConfig, tensors: dict[str, torch.Tensor], obs_dim: int,
                   act_dim: int, device: str = "cpu") -> Callable[[np.ndarray, Sequence[int]],
                                                                  np.ndarray]:
    """The greedy policy of one of our saved actors (:func:`learner_snapshots`' row),
    loaded into a population of one of ``config``'s algorithm (clamped to [-1, 1], as in
    training); a member acts bit for bit as it did in its population. Its initial weights
    come from a generator of its own: no training generator is drawn from."""
    from harness.contract import short
    from harness.training.algos import LEARNERS
    from harness.training.ensemble import member_generators

    torch.set_num_threads(config.threads)
    dev = torch.device(device)
    learner = LEARNERS[config.algo]([config], obs_dim, act_dim, dev,
                                    member_generators([config.seed], dev))
    row = tensors.get("actor")
    want = learner.actor.flat.shape[1]
    if set(tensors) != {"actor"} or row is None or tuple(row.shape) != (want,):
        found = {n: tuple(t.shape) for n, t in tensors.items()}
        raise PolicyError(f"the saved actor {short(found)} is not the one its config builds "
                          f"({config.algo}, hidden {config.hidden}: actor ({want},))")
    with torch.no_grad():
        learner.actor.flat.copy_(row.to(dev, learner.actor.flat.dtype).view(1, want))

    def greedy(obs: np.ndarray, members: Sequence[int]) -> np.ndarray:
        # One member, its observations as a batch: [1, n, obs] (n = 1 in evaluations).
        x = torch.as_tensor(np.asarray(obs), dtype=torch.float32, device=dev).unsqueeze(0)
        with torch.no_grad():
            return learner.greedy(x)[0].clamp(-1.0, 1.0).cpu().numpy()
    return greedy

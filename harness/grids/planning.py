"""What a grid needs done (against the store), and how it is packed into populations.

:func:`plan` reads the store: each run of the grid is done (a FINISHED run exists), busy
(a live process runs it, or another driver holds its claim, ``harness.ownership``), resume
(its run was left by a dead process, or ended KILLED: it is trained again in that same
MLflow run) or start. A driver claims what it will train, then reads the store again,
so a configuration another driver finished meanwhile is not trained twice.
:func:`pack` turns the runs to do into populations: first the populations that have a
checkpoint (a stopped population resumes whole, as it was), then the rest grouped by
what must be shared (``harness.training.algos.SHARED_FIELDS``: the algorithm, the network and
batch shapes, the schedule) and cut into populations of K members. ``K = auto`` picks
the K whose populations, spread longest-first over the workers, finish soonest by the
cost model below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from harness.config import PEER_ALGOS, TORCHRL_ALGOS, RunConfig
from harness.contract import FINAL_EVAL_POLICIES, recorded_episodes
from harness.grids.grid import Grid, RunSpec, expand
from harness.grids.selection import Selection
from harness.ownership import Claims, holder
from harness.store import tracking
from harness.training.algos import SHARED_FIELDS
from harness.training.checkpointing import checkpoint


@dataclass
class Planned:
    """One run of the grid and what the launcher will do with it."""

    spec: RunSpec
    action: Literal["start", "resume", "done", "busy"]
    run_id: str = ""  # the FINISHED run (done), the KILLED/orphan run (resume), the live run
    holder: str = ""  # busy: who holds the claim (``pid@host since …``), when it is that
    episodes_done: int | None = None  # busy/resume: episodes its run has recorded so far


@dataclass
class Population:
    """Runs trained together in one process (a single run: a population of one)."""

    specs: list[RunSpec]
    resumed: bool = False  # rebuilt from a population checkpoint
    cost: float = field(default=0.0, compare=False)

    @property
    def label(self) -> str:
        """e.g. ``sac ×6`` for messages and progress."""
        return f"{self.specs[0].config.algo} ×{len(self.specs)}"


def plan(grid: Grid, tracking_uri: str, stale_after_s: float, dry_run: bool,
         claims: Claims | None = None, selection: Selection | None = None
         ) -> tuple[list[Planned], list[str]]:
    """What to do with each run of the grid (of ``selection`` only, when given, with the
    other members of their checkpointed populations), and the orphans (marked unless
    ``dry_run``).

    With ``claims``, every run to do is claimed (or found claimed elsewhere: busy) and
    the store read again; without, claims are only looked at. Read-only when
    ``dry_run``: a store that does not exist is not created.
    """
    orphans = tracking.mark_orphans(grid.name, tracking_uri, stale_after_s=stale_after_s,
                                    dry_run=dry_run)
    hashes = _with_checkpoint_mates(grid, selection) if selection else None
    planned = _classify(grid, tracking_uri, orphans, hashes)
    if claims is not None:
        _claim(grid.name, planned, claims)
        planned = _classify(grid, tracking_uri, orphans, hashes)  # finished meanwhile
    for p in planned:
        key = p.spec.config_hash
        if p.action in ("start", "resume") and (
                key not in claims.held if claims is not None else holder(grid.name, key)):
            p.action, p.holder = "busy", holder(grid.name, key) or "another process"
            p.episodes_done = None  # claimed, perhaps queued: its run is not live yet
        elif claims is not None and p.action in ("done", "busy"):
            claims.release(key)
    return planned, orphans


def _with_checkpoint_mates(grid: Grid, selection: Selection) -> set[str]:
    """The config hashes of the selected runs, and of every other member of a
    checkpointed population one of them is in (a population resumes whole)."""
    chosen = {s.config_hash for s in selection.specs(grid)}
    for members in checkpoint.populations(grid.name).values():
        if set(members) & chosen:
            chosen |= set(members)
    return chosen


def _classify(grid: Grid, tracking_uri: str, orphans: list[str],
              hashes: set[str] | None) -> list[Planned]:
    runs = tracking.existing_runs(grid.name, tracking_uri)
    planned = []
    for spec in expand(grid):
        if hashes is not None and spec.config_hash not in hashes:
            continue
        found = sorted(runs.get(spec.config_hash, []), key=lambda r: -r.start_time)
        finished = [r for r in found if r.status == "FINISHED"]
        live = [r for r in found if r.status == "RUNNING" and r.run_id not in orphans]
        dead = [r for r in found if r.run_id in orphans or r.status == "KILLED"]
        if finished:
            planned.append(Planned(spec, "done", finished[0].run_id))
        elif live:
            planned.append(Planned(spec, "busy", live[0].run_id,
                                   episodes_done=recorded_episodes(live[0].tags)))
        elif dead:
            planned.append(Planned(spec, "resume", dead[0].run_id,
                                   episodes_done=recorded_episodes(dead[0].tags)))
        else:
            planned.append(Planned(spec, "start"))
    return planned


def _claim(experiment: str, planned: list[Planned], claims: Claims) -> None:
    """Claim the runs to do: a checkpointed population whole (or not at all), first."""
    todo = {p.spec.config_hash for p in planned if p.action in ("start", "resume")}
    for members in checkpoint.populations(experiment).values():
        if set(members) & todo:
            claims.claim(members)  # all or nothing: two drivers never share a checkpoint
            todo -= set(members)
    for key in sorted(todo):
        claims.claim([key])


# -- cost model (docs/populations.md, docs/profiles.md): CPU seconds of a population -----
# Measured as process CPU time on one core of this machine with the lock-step rollout
# (so a loaded machine's smaller share of its cores is not in them: MACHINE_FACTOR is),
# at the quick profile (width 64, batch 64): the env step and the updates by
# ``benchmarks/population.py --costs``, the frame's rest as what whole runs at K = 1, 6
# and 12 took beyond those (docs/profiles.md).
ENV_STEP_S = 0.00065  # one member's env step (PyBullet's sub-steps, reward, guide)
# The same on the kinematic arm (env option arm: kinematic, no dynamics sub-steps): the
# env alone is ≈ 4× cheaper (0.075 against 0.31 ms on an idle core, issue 36).
KINEMATIC_STEP_S = 0.00017
FRAME_S = 0.0025  # a lock-step frame's acting, replay writes and bookkeeping, whatever K
MEMBER_FRAME_S = 0.00025  # the same, per member (its noise, replay row, episode record)
UPDATE_OVERHEAD_S = {"ddpg": 0.0025, "td3": 0.0025, "sac": 0.0045,  # per stacked update
                     # a TorchRL loss's vmapped update: ≈ 5–6 ms a call (issue 38's planning)
                     **dict.fromkeys(TORCHRL_ALGOS, 0.0055)}
# Per member, at 64/64. TorchRL's: relative to its DDPG as measured side by side (three
# populations of 5, Pendulum, 256/256, one study on 2 cores, episodes in the same 40 min:
# DDPG 75, TD3 60, REDQ 12; docs/profiles.md); CrossQ ≈ 1.5 × SAC (its concatenated batch;
# 916 against 597 s a run, two sittings apart).
UPDATE_MEMBER_S = {"ddpg": 0.00035, "td3": 0.00035, "sac": 0.00055,
                   "torchrl-ddpg": 0.00035, "torchrl-td3": 0.00045, "torchrl-sac": 0.00055,
                   "torchrl-crossq": 0.0008, "torchrl-redq": 0.0026}
FINAL_STEP_S = ENV_STEP_S + 0.0001  # a final-evaluation step: the env, one actor row
START_S = 1.0  # a population's start-up (its process, MLflow runs, PyBullet worlds)
START_MEMBER_S = 0.3  # the same, per member
GRID_START_S = 8.0  # once per grid: the MLflow store (created or opened) and the pool
MAX_AUTO_K = 20  # K = auto tries up to 20 members a population (docs/populations.md)


def population_cost(configs: list[RunConfig]) -> float:
    """Estimated CPU seconds of a population on one core: its frames (env steps, acting,
    bookkeeping, the stacked update), its greedy evaluations and its start-up; used to
    choose K, the order, and (× :data:`MACHINE_FACTOR`) the estimates."""
    cfg, k = configs[0], len(configs)
    work = (cfg.hidden ** 2 * cfg.batch_size) / (64 ** 2 * 64)
    per_member = UPDATE_MEMBER_S.get(cfg.algo, 0.0005) * work ** 0.8
    env_s = sum(env_step_s(c) for c in configs) / k
    frame = (FRAME_S + (env_s + MEMBER_FRAME_S) * k + cfg.updates_per_step
             * (UPDATE_OVERHEAD_S.get(cfg.algo, 0.0045) + per_member * k))
    # Each member's evaluations (every eval_every episodes and at its last), played alone
    # with the population's stacked greedy forward, and the two baselines played once.
    evals = math.ceil(cfg.episodes / cfg.eval_every) + 2
    eval_steps = evals * cfg.eval_episodes * cfg.max_steps * k
    # The final evaluation: final and best actors, guide, rest, each member alone.
    final_steps = len(FINAL_EVAL_POLICIES) * cfg.final_eval_episodes * cfg.max_steps * k
    return (cfg.episodes * cfg.max_steps * frame + eval_steps * (env_s + FRAME_S)
            + final_steps * (FINAL_STEP_S - ENV_STEP_S + env_s) + START_S
            + START_MEMBER_S * k)


def env_step_s(config: RunConfig) -> float:
    """The model's cost of one env step of ``config``: the kinematic arm's or the rest's."""
    return KINEMATIC_STEP_S if config.env_options.get("arm") == "kinematic" else ENV_STEP_S


#: How much longer than :func:`population_cost` a population takes on this 2-core machine
#: in wall time (measured, docs/profiles.md): the model is CPU time on one core, which a
#: worker has to itself on an idle machine (×≈ 1.1); with a study on both cores a worker
#: gets about half of one (× 2–2.5). Estimates before a grid (``--dry-run``) multiply the
#: model by this; the ETA during a grid replaces it by the rate measured then.
MACHINE_FACTOR = 2.0


def member_steps(configs: list[RunConfig]) -> int:
    """Env steps the runs take at most (episodes × max_steps, summed over the runs)."""
    return sum(c.episodes * c.max_steps for c in configs)


def estimate_s(costs: list[float], workers: int, factor: float = MACHINE_FACTOR) -> float:
    """Wall seconds of populations of model ``costs`` on ``workers`` on this machine (and
    the grid's own start-up, when there is anything to do)."""
    return (makespan(costs, workers) + (GRID_START_S if costs else 0.0)) * factor


def makespan(costs: list[float], workers: int) -> float:
    """Longest-first greedy schedule of ``costs`` on ``workers``: when the last one ends."""
    loads = [0.0] * max(workers, 1)
    for cost in sorted(costs, reverse=True):
        loads[loads.index(min(loads))] += cost
    return max(loads)


def _shared_key(config: RunConfig) -> tuple[str, ...]:
    if config.algo in PEER_ALGOS:  # a peer (sb3-*) run is a population of one
        return (config.config_hash(),)
    return tuple(repr(getattr(config, name, None)) for name in SHARED_FIELDS)


def _split(specs: list[RunSpec], k: int) -> list[list[RunSpec]]:
    """``specs`` in ceil(n / k) populations of near-equal size (in grid order)."""
    n_pop = math.ceil(len(specs) / k)
    size, extra = divmod(len(specs), n_pop)
    out, start = [], 0
    for i in range(n_pop):
        end = start + size + (1 if i < extra else 0)
        out.append(specs[start:end])
        start = end
    return out


def pack(grid_name: str, todo: list[RunSpec], population: int | None, workers: int,
         every: list[RunSpec] | None = None, max_s: float | None = None) -> list[Population]:
    """Populations for ``todo`` (``population``: K, or None for auto), longest first.

    ``every`` is every run of the grid: a checkpointed population is rebuilt with all of
    its members, also those already done (they are skipped inside it). ``max_s``: no new
    population is estimated (model × :data:`MACHINE_FACTOR`) to take longer than this
    many seconds — auto K tries only such K (K = 1 when none fits), a given K is lowered
    until it fits — so each population can finish inside one sitting
    (``harness grid --max-hours``).
    """
    by_hash = {s.config_hash: s for s in todo}
    out: list[Population] = []
    taken: set[str] = set()
    expanded = {s.config_hash: s for s in (every or todo)}
    for _key, members in checkpoint.populations(grid_name).items():
        if not set(members) & set(by_hash) - taken:
            continue
        if not all(h in expanded for h in members):
            continue  # the grid no longer holds every member: its todo ones start afresh
        out.append(Population([expanded[h] for h in members], resumed=True))
        taken.update(members)
    groups: dict[tuple[str, ...], list[RunSpec]] = {}
    for spec in todo:
        if spec.config_hash not in taken:
            groups.setdefault(_shared_key(spec.config), []).append(spec)
    fixed_cost = [population_cost([s.config for s in p.specs]) for p in out]

    def fits(chunks: list[list[RunSpec]]) -> bool:
        return max_s is None or all(population_cost([s.config for s in c]) * MACHINE_FACTOR
                                    <= max_s for c in chunks)

    if population is not None:
        k = population
        chunks = [c for g in groups.values() for c in _split(g, k)]
        while k > 1 and not fits(chunks):
            k -= 1
            chunks = [c for g in groups.values() for c in _split(g, k)]
    else:
        best: tuple[float, int, list[list[RunSpec]]] | None = None
        largest = min(MAX_AUTO_K, max((len(g) for g in groups.values()), default=1))
        for k in range(1, largest + 1):
            cand = [c for g in groups.values() for c in _split(g, k)]
            if k > 1 and not fits(cand):
                continue
            span = makespan(fixed_cost + [population_cost([s.config for s in c])
                                          for c in cand], workers)
            if best is None or span < best[0] * 0.999:
                best = (span, k, cand)
        chunks = best[2] if best else []
    out += [Population(c) for c in chunks]
    for p in out:
        p.cost = population_cost([s.config for s in p.specs])
    return sorted(out, key=lambda p: p.cost, reverse=True)

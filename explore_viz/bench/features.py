"""Benchmarks of the geodesic features and actor (``python -m explore_viz.bench.features``).

* ``bench_features``: µs per sample of ``features.geodesic_inputs`` against the forward pass of
  the ``compact`` and ``geodesic`` actors at the same batch.
* ``fit_frontier``: can an architecture learn nearest-frontier navigation? Supervised fit of the
  frontier baseline's choices (plain cross-entropy on its actions, same samples and updates for
  every arch), scored on held-out episodes with ties counted as correct: where the baseline moved
  toward a frontier, any allowed first move of a shortest path (not onto a linked agent) is right;
  elsewhere (comm every 5 steps, a random step after a failed move) only its own action is;
  "far" scores the steps toward a frontier 5 or more moves away.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from explore_viz.env import BatchedExplorationEnv, EnvConfig
from explore_viz.env.grid import MOVES, N_MOVES, TM_LINKED_AGENT
from explore_viz.learn.baselines import FrontierBatch
from explore_viz.learn.features import geodesic_distances, geodesic_inputs
from explore_viz.learn.networks import build_actor, n_parameters

FAR = 5  # moves to the nearest frontier beyond which a step toward it counts as "far"


def _best_seconds(fn: Any, repeats: int = 7) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def frontier_samples(config: EnvConfig, num_envs: int, steps: int, seed: int) -> dict[str, np.ndarray]:
    """Observations, masks and actions of the frontier baseline on a batched env, with the set of
    actions counted as correct (see the module docstring) and whether it moved toward a frontier."""
    B, N, n = num_envs, config.n_agents, config.grid_size
    env = BatchedExplorationEnv(config, num_envs=B, autoreset=True)
    obs, masks = env.reset(seed=seed)
    expert = FrontierBatch(B, N, seed=seed)
    out: dict[str, list[np.ndarray]] = {"obs": [], "masks": [], "labels": [], "correct": [], "toward": [], "distance": []}
    for _ in range(steps):
        flat = obs.reshape(B * N, 3, n, n)
        mask = masks.reshape(B * N, 10)
        actions = expert.act(obs, masks)
        labels = actions.reshape(-1)
        d_front, _, bits = geodesic_distances(flat)
        self_cell = (flat[:, 2] == 3).reshape(B * N, -1).argmax(axis=1)
        ty = np.clip(self_cell[:, None] // n + MOVES[:, 0], 0, n - 1)
        tx = np.clip(self_cell[:, None] % n + MOVES[:, 1], 0, n - 1)
        linked = flat[np.arange(B * N)[:, None], 2, ty, tx] == TM_LINKED_AGENT
        first = ((bits[:, None] >> np.arange(N_MOVES, dtype=np.uint8)) & 1).astype(bool)
        closer = np.zeros((B * N, 10), dtype=bool)
        closer[:, :N_MOVES] = first & mask[:, :N_MOVES].astype(bool) & ~linked
        correct = np.zeros((B * N, 10), dtype=bool)
        correct[np.arange(B * N), labels] = True
        toward = closer[np.arange(B * N), labels]
        correct[toward] = closer[toward]
        out["obs"].append(flat.copy())
        out["masks"].append(mask.copy())
        out["labels"].append(labels)
        out["correct"].append(correct)
        out["toward"].append(toward)
        out["distance"].append(d_front.reshape(B * N, -1)[np.arange(B * N), self_cell])
        obs, masks, _, term, trunc, _ = env.step(actions)
        if (term | trunc).any():
            expert.reset(np.flatnonzero(term | trunc))
    return {k: np.concatenate(v) for k, v in out.items()}


def _scores(actor: torch.nn.Module, data: dict[str, np.ndarray], batch: int = 512) -> dict[str, float]:
    preds = []
    with torch.no_grad():
        for i in range(0, len(data["labels"]), batch):
            logits = actor(torch.from_numpy(data["obs"][i:i + batch]), torch.from_numpy(data["masks"][i:i + batch]))
            preds.append(logits.argmax(-1).numpy())
    pred = np.concatenate(preds)
    rows = np.arange(len(pred))
    ok = data["correct"][rows, pred]
    toward = data["toward"]
    far = toward & (data["distance"] >= FAR)
    return {"exact": float((pred == data["labels"]).mean()), "ties_correct": float(ok.mean()),
            "toward_frontier": float(ok[toward].mean()), "toward_share": float(toward.mean()),
            "toward_far": float(ok[far].mean()), "far_share": float(far.mean())}


def fit_frontier(grid_size: int = 50, n_agents: int = 4, num_envs: int = 16, steps: int = 300,
                 updates: int = 400, batch_size: int = 256, lr: float = 1e-3, seed: int = 0,
                 archs: tuple[str, ...] = ("compact", "geodesic"), threads: int = 1) -> dict[str, Any]:
    """Print and return held-out scores of each arch after the same supervised fit."""
    torch.set_num_threads(threads)
    config = EnvConfig(grid_size=grid_size, n_agents=n_agents)
    train = frontier_samples(config, num_envs, steps, seed=seed)
    test = frontier_samples(config, max(1, num_envs // 4), steps, seed=seed + 10_000)
    rng = np.random.default_rng(seed)
    out: dict[str, Any] = {"train_samples": len(train["labels"]), "test_samples": len(test["labels"]),
                           "updates": updates, "batch_size": batch_size, "archs": {}}
    for arch in archs:
        torch.manual_seed(seed)
        actor = build_actor(arch, grid_size)
        opt = torch.optim.Adam(actor.parameters(), lr=lr, eps=1e-5)
        t0 = time.perf_counter()
        for _ in range(updates):
            mb = rng.integers(0, len(train["labels"]), size=batch_size)
            logits = actor(torch.from_numpy(train["obs"][mb]), torch.from_numpy(train["masks"][mb]))
            loss = F.cross_entropy(logits, torch.from_numpy(train["labels"][mb]))
            opt.zero_grad()
            loss.backward()
            opt.step()
        seconds = time.perf_counter() - t0
        actor.eval()
        out["archs"][arch] = {"params": n_parameters(actor), "train_s": seconds, "final_loss": float(loss.detach()),
                              **_scores(actor, test)}
    print(f"fit of the frontier baseline: {out['train_samples']:,} training samples, {updates} updates of "
          f"{batch_size}, {out['test_samples']:,} held-out samples")
    print(f"{'arch':<9} {'params':>8} {'exact':>6} {'ties ok':>8} {'toward':>7} {'far':>6} {'train s':>8}")
    for arch, r in out["archs"].items():
        print(f"{arch:<9} {r['params']:>8,} {r['exact']:>6.3f} {r['ties_correct']:>8.3f} "
              f"{r['toward_frontier']:>7.3f} {r['toward_far']:>6.3f} {r['train_s']:>8.1f}")
    if out["archs"]:
        r = next(iter(out["archs"].values()))
        print(f"toward: held-out samples where the baseline moved toward a frontier ({r['toward_share']:.0%}); "
              f"far: those {FAR}+ moves from it ({r['far_share']:.0%})")
    return out


def bench_features(grid_size: int = 50, n_agents: int = 4, batch: int = 256, threads: int = 1) -> dict[str, Any]:
    """Print and return µs per sample of the geodesic inputs and of the actors' forward passes."""
    torch.set_num_threads(threads)
    config = EnvConfig(grid_size=grid_size, n_agents=n_agents)
    data = frontier_samples(config, max(1, batch // n_agents), 60, seed=0)
    obs = data["obs"][-batch:]
    o, m = torch.from_numpy(obs), torch.from_numpy(data["masks"][-batch:])
    window = grid_size
    out: dict[str, Any] = {"grid_size": grid_size, "batch": batch, "threads": threads,
                           "distances_us": _best_seconds(lambda: geodesic_distances(obs)) / batch * 1e6,
                           "inputs_us": _best_seconds(lambda: geodesic_inputs(obs, window)) / batch * 1e6}
    for arch in ("compact", "geodesic"):
        actor = build_actor(arch, grid_size).eval()
        with torch.no_grad():
            out[f"{arch}_forward_us"] = _best_seconds(lambda: actor(o, m)) / batch * 1e6
    print(f"geodesic features, {grid_size}x{grid_size}, batch {batch}, {threads} thread(s), µs per sample: "
          f"distances {out['distances_us']:.1f}, actor inputs {out['inputs_us']:.1f}; forward pass "
          f"compact {out['compact_forward_us']:.1f}, geodesic {out['geodesic_forward_us']:.1f} (inputs included)")
    return out


if __name__ == "__main__":
    import tyro

    tyro.extras.subcommand_cli_from_dict({"features": bench_features, "fit": fit_frontier})

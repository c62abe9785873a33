"""Fast unit tests of explore_viz.learn: HAPPO math by hand, networks, checkpoints, policy folders."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from explore_viz.env import EnvConfig
from explore_viz.errors import UserError
from explore_viz.learn import checkpoint as ckpt
from explore_viz.learn.happo import (
    Happo,
    HappoConfig,
    ValueNorm,
    compute_gae,
    happo_surrogate,
    masked_log_probs,
    sequential_actor_update,
    update_factor,
)
from explore_viz.learn.networks import (
    MASKED_LOGIT,
    CompactActor,
    PaperActor,
    PaperCritic,
    build_actor,
    egocentric_crop,
    n_parameters,
    own_positions,
)
from explore_viz.learn.policy import load_actors, load_policy, save_policy_folder

# --- HAPPO math against numbers worked by hand ---------------------------------------------------
#
# Three samples, clip eps = 0.2:
#   pi_old(a|o) = 0.5, 0.25, 0.1   pi_new(a|o) = 0.55, 0.15, 0.15   -> ratio r = 1.1, 0.6, 1.5
#   A = 1, -2, 0.5                 factor M (earlier agents) = 1, 0.5, 2
#   r·A            = 1.1, -1.2, 0.75
#   clip(r)·A      = 1.1, -1.6, 0.6      (clip(0.6) = 0.8, clip(1.5) = 1.2)
#   min            = 1.1, -1.6, 0.6
#   M·min          = 1.1, -0.8, 1.2      mean = 1.5 / 3 = 0.5  -> loss = -0.5
#   d loss / d log pi_new: only sample 0 is unclipped: -M·A·r / 3 = -1.1 / 3; others 0.
#   next factor = M · r = 1.1, 0.3, 3.0

OLD = torch.log(torch.tensor([0.5, 0.25, 0.1]))
NEW = torch.log(torch.tensor([0.55, 0.15, 0.15]))
ADV = torch.tensor([1.0, -2.0, 0.5])
FACTOR = torch.tensor([1.0, 0.5, 2.0])


def test_happo_clipped_objective_by_hand() -> None:
    new = NEW.clone().requires_grad_(True)
    loss, ratio = happo_surrogate(new, OLD, ADV, FACTOR, clip=0.2)
    assert torch.allclose(ratio, torch.tensor([1.1, 0.6, 1.5]), atol=1e-6)
    assert float(loss.detach()) == pytest.approx(-0.5, abs=1e-6)
    loss.backward()
    assert torch.allclose(new.grad, torch.tensor([-1.1 / 3, 0.0, 0.0]), atol=1e-6)


def test_correction_factor_by_hand() -> None:
    assert torch.allclose(update_factor(FACTOR, NEW, OLD), torch.tensor([1.1, 0.3, 3.0]), atol=1e-6)


def test_gae_with_truncation_by_hand() -> None:
    # gamma 0.9, lambda 0.5. Step 1 is truncated (bootstrap V(final) = 0.9, trace cut);
    # step 2 continues into the rollout's last state (V = 0.7).
    # delta2 = 2 + .9·.7 − .3 = 2.33; delta1 = 0 + .9·.9 − .4 = .41; delta0 = 1 + .9·.4 − .5 = .86
    # A = [.86 + .45·.41, .41, 2.33] = [1.0445, .41, 2.33]; R = A + V = [1.5445, .81, 2.63]
    r = np.array([1.0, 0.0, 2.0]).reshape(3, 1, 1)
    v = np.array([0.5, 0.4, 0.3]).reshape(3, 1, 1)
    nv = np.array([0.4, 0.9, 0.7]).reshape(3, 1, 1)
    d = np.array([0.0, 1.0, 0.0]).reshape(3, 1, 1)
    adv, ret = compute_gae(r, v, nv, d, gamma=0.9, lam=0.5)
    assert np.allclose(adv.ravel(), [1.0445, 0.41, 2.33], atol=1e-5)
    assert np.allclose(ret.ravel(), [1.5445, 0.81, 2.63], atol=1e-5)


class TinyActor(nn.Module):
    """Logits from a linear map of a float feature vector (stands in for a conv actor)."""

    def __init__(self, seed: int) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.lin = nn.Linear(4, 10)
        with torch.no_grad():
            self.lin.weight.copy_(torch.randn(10, 4, generator=g))

    def forward(self, obs: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        return self.lin(obs.float())


def test_sequential_update_passes_factor_of_earlier_agents() -> None:
    torch.manual_seed(0)
    n = 16
    actors = [TinyActor(1), TinyActor(2)]
    opts = [torch.optim.SGD(a.parameters(), lr=0.5) for a in actors]
    obs = [torch.randn(n, 4), torch.randn(n, 4)]
    masks = [torch.ones(n, 10), torch.ones(n, 10)]
    with torch.no_grad():
        acts = [torch.distributions.Categorical(logits=a(o)).sample() for a, o in zip(actors, obs)]
        old = [masked_log_probs(a(o), x)[0] for a, o, x in zip(actors, obs, acts)]
    adv = torch.randn(n)
    cfg = HappoConfig(ppo_epochs=2, entropy_coef=0.0)
    _, factors = sequential_actor_update(actors, opts, [1, 0], obs, masks, acts, old, [adv, adv], cfg,
                                         np.random.default_rng(0))
    assert torch.equal(factors[0], torch.ones(n))  # the first agent (id 1) sees M = A
    with torch.no_grad():
        new1 = masked_log_probs(actors[1](obs[1]), acts[1])[0]
    assert torch.allclose(factors[1], torch.exp(new1 - old[1]), atol=1e-6)
    assert not torch.allclose(factors[1], torch.ones(n))  # agent 1 did change


def test_masked_sampling_and_log_probs() -> None:
    actor = CompactActor(12)
    obs = torch.full((64, 3, 12, 12), 2, dtype=torch.uint8)
    obs[:, 2] = 0
    obs[:, 2, 4, 5] = 3
    mask = torch.zeros(64, 10, dtype=torch.int8)
    mask[:, [2, 8]] = 1
    logits = actor(obs, mask)
    assert (logits[:, [0, 1, 3, 4, 5, 6, 7, 9]] == MASKED_LOGIT).all()
    a = torch.multinomial(torch.softmax(logits, -1), 20, replacement=True)
    assert set(a.unique().tolist()) <= {2, 8}
    logp, ent = masked_log_probs(logits, torch.full((64,), 2))
    assert torch.isfinite(logp).all() and (ent <= math.log(2) + 1e-5).all()


def test_value_norm_round_trip() -> None:
    vn = ValueNorm(1)
    x = np.array([[1.0], [3.0], [5.0]])
    vn.update(x)
    mean, var = vn.stats()
    assert mean[0] == pytest.approx(3.0) and var[0] == pytest.approx(8.0 / 3.0)
    assert np.allclose(vn.denormalize(vn.normalize(x)), x, atol=1e-5)


# --- networks ---------------------------------------------------------------------------------


def test_paper_actor_layer_shapes() -> None:
    actor = PaperActor(50)
    shapes = {}
    actor.trunk.conv.register_forward_hook(lambda m, i, o: shapes.__setitem__("conv", tuple(o.shape[1:])))
    actor.trunk.fc1.register_forward_hook(lambda m, i, o: shapes.__setitem__("fc1", (i[0].shape[1], o.shape[1])))
    actor.trunk.fc2.register_forward_hook(lambda m, i, o: shapes.__setitem__("fc2", tuple(o.shape[1:])))
    obs = torch.zeros(2, 3, 50, 50, dtype=torch.uint8)
    out = actor(obs, torch.ones(2, 10))
    assert shapes == {"conv": (64, 48, 48), "fc1": (64 * 48 * 48, 128), "fc2": (128,)}
    assert out.shape == (2, 10)
    assert actor.trunk.conv.kernel_size == (3, 3) and actor.trunk.conv.stride == (1, 1)
    assert PaperCritic(50)(obs).shape == (2, 1)
    assert n_parameters(actor) == 64 * 3 * 9 + 64 + 147456 * 128 + 128 + 128 * 128 + 128 + 128 * 10 + 10


def test_compact_is_small_and_egocentric() -> None:
    assert n_parameters(build_actor("compact", 50)) < 0.5e6
    obs = torch.zeros(1, 3, 5, 5, dtype=torch.uint8)
    obs[0, 1] = torch.arange(25).reshape(5, 5) % 3
    obs[0, 2, 1, 3] = 3
    ys, xs = own_positions(obs)
    assert (int(ys), int(xs)) == (1, 3)
    crop = egocentric_crop(obs, ys, xs, 5)
    assert crop[0, 1, 2, 2] == obs[0, 1, 1, 3]  # the agent sits in the window's centre
    assert (crop[0, :, 0] == 4).all() and (crop[0, :, :, 4] == 4).all()  # y=-1 and x=5 are off-map
    assert torch.equal(crop[0, 1, 1:, :4], obs[0, 1, 0:4, 1:5])


# --- checkpoints and policy folders ------------------------------------------------------------

SMALL = EnvConfig(grid_size=12, n_agents=2, max_steps=10)


def test_trainer_state_round_trip(tmp_path) -> None:
    a = Happo(HappoConfig(num_envs=2), SMALL, seed=3, threads=1)
    a.iteration()
    tensors, meta = a.state_tensors()
    ckpt.save_tensors_atomic(tmp_path / "s.safetensors", tensors)
    ckpt.save_json_atomic(tmp_path / "s.json", meta)
    b = Happo(HappoConfig(num_envs=2), SMALL, seed=3, threads=1)  # a fresh start of the same run
    b.load_state_tensors(ckpt.load_tensors(tmp_path / "s.safetensors"), ckpt.load_json(tmp_path / "s.json"))
    sa, sb = a.iteration(), b.iteration()
    assert sa["ep_return"] == sb["ep_return"]
    for x, y in zip(a.actors + [a.critic], b.actors + [b.critic]):
        for p, q in zip(x.parameters(), y.parameters()):
            assert torch.equal(p, q)


def test_proper_time_limit_bootstrap() -> None:
    h = Happo(HappoConfig(num_envs=2), SMALL.replace(max_steps=4, coverage_target=1.0), seed=0, threads=1)
    for p in h.critic.parameters():
        nn.init.zeros_(p)
    nn.init.constant_(h.critic.head.bias, 0.7)
    batch = h.collect()
    expected = h.value_norm.denormalize(np.array([[0.7]]))[0, 0]
    assert batch["dones"][-1].all()  # every env is truncated at max_steps
    assert np.allclose(batch["next_values"], expected)  # V(final_state) at truncation, V(s') before
    h.cfg.use_proper_time_limits = False
    batch = h.collect()
    assert np.allclose(batch["next_values"][-1], 0.0) and np.allclose(batch["next_values"][:-1], expected)


def test_policy_folder_round_trip_and_mismatch(tmp_path) -> None:
    actors = [build_actor("compact", 12) for _ in range(2)]
    save_policy_folder(tmp_path / "pol", actors, "compact", SMALL, half=True)
    loaded, meta = load_actors(tmp_path / "pol", SMALL)
    assert meta["grid_size"] == 12 and meta["n_agents"] == 2
    for a, b in zip(actors, loaded):
        for (k, p), q in zip(a.state_dict().items(), b.state_dict().values()):
            assert q.dtype == torch.float32, k
            assert torch.allclose(p, q, atol=1e-3, rtol=1e-3)
    pol = load_policy(tmp_path / "pol", SMALL)
    assert pol.n_agents == 2
    with pytest.raises(UserError, match="12x12 grid.*50x50"):
        load_policy(tmp_path / "pol", EnvConfig())
    with pytest.raises(UserError, match="controls 2 agents.*has 3"):
        load_policy(tmp_path / "pol", SMALL.replace(n_agents=3))
    with pytest.raises(UserError, match="architecture 'compact', expected 'paper'"):
        load_actors(tmp_path / "pol", SMALL, arch="paper")
    with pytest.raises(UserError, match="no such folder"):
        load_policy(tmp_path / "nope", SMALL)
    # A tampered file that no longer fits the network is a one-line UserError too.
    ckpt.save_tensors_atomic(tmp_path / "pol" / "agent_1.safetensors",
                             ckpt.module_tensors(build_actor("compact", 20)))
    with pytest.raises(UserError, match="has shape"):
        load_policy(tmp_path / "pol", SMALL)


def test_policy_act_dict_interface() -> None:
    from explore_viz.env import ExplorationEnv

    env = ExplorationEnv(SMALL)
    obs, _ = env.reset(seed=5)
    for spec in ("frontier", "random"):
        pol = load_policy(spec, SMALL, seed=0)
        pol.reset()
        acts = pol.act(obs)
        assert set(acts) == {"agent_0", "agent_1"}
        assert all(obs[a]["action_mask"][v] == 1 for a, v in acts.items())


def test_frontier_kernel_matches_numpy_reference() -> None:
    # The numba BFS (first moves of shortest paths to the nearest frontier) against the numpy
    # multi-source BFS from the frontier: a move is "closer" iff it lands one step nearer.
    from explore_viz.env.grid import MOVES
    from explore_viz.learn.baselines import _first_moves, frontier_distance

    rng = np.random.default_rng(0)
    n, M = 16, 40
    coll = np.where(rng.random((M, n, n)) < 0.15, 1, 0).astype(np.uint8)
    yy, xx = np.mgrid[0:n, 0:n]
    for m in range(M):  # known: a random box around the agent, minus a few unknown pockets
        r = rng.integers(3, 8)
        outside = (np.abs(yy - 8) > r) | (np.abs(xx - 8 - rng.integers(-2, 3)) > r)
        coll[m][outside | (rng.random((n, n)) < 0.02)] = 2
    coll[:, 8, 8] = 0
    py = np.full(M, 8)
    px = np.full(M, 8)
    bits = _first_moves(coll, py, px, MOVES)
    dist = frontier_distance(coll, py, px)
    for m in range(M):
        here = dist[m, 8, 8]
        expect = 0
        for a, (dy, dx) in enumerate(MOVES):
            ty, tx = 8 + dy, 8 + dx
            if coll[m, ty, tx] != 0 or (dy and dx and (coll[m, ty, 8] != 0 or coll[m, 8, tx] != 0)):
                continue
            if here > 0 and dist[m, ty, tx] == here - 1:
                expect |= 1 << a
        assert bits[m] == expect, m
    assert (bits > 0).sum() > M // 2  # the case is not vacuous


# --- the compact networks' batched encoding (equal to the per-sample reference) ----------------


def _reference_compact_logits(actor: CompactActor, obs: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The compact actor's forward as first written: a Python loop of slices per sample for the
    egocentric crop, one comparison per plane."""
    n, w = obs.shape[-1], actor.spec.window
    half = w // 2
    flat = (obs[:, 2] == 3).flatten(1).to(torch.uint8).argmax(dim=1)
    padded = torch.nn.functional.pad(obs, (half, half, half, half), value=4)
    crop = torch.stack([padded[b, :, y:y + w, x:x + w] for b, (y, x) in enumerate(zip((flat // n).tolist(),
                                                                                      (flat % n).tolist()))])
    spec, coll, trans = crop[:, 0], crop[:, 1], crop[:, 2]
    planes = torch.stack([coll == 0, coll == 1, coll == 2, spec < 2, trans == 1, trans == 2, trans == 3, coll == 4],
                         1).float()
    spec, coll, trans = obs[:, 0], obs[:, 1], obs[:, 2]
    cp = torch.stack([coll == 1, coll == 2, spec < 2, trans == 3], dim=1).float()
    c = actor.spec.coarse
    pooled = (torch.nn.functional.avg_pool2d(cp, n // c) if n % c == 0
              else torch.nn.functional.adaptive_avg_pool2d(cp, c)).flatten(1)
    h = torch.relu(actor.fc1(torch.cat([actor.local(planes), pooled], 1)))
    return actor.head(torch.relu(actor.fc2(h))).masked_fill(mask == 0, MASKED_LOGIT)


def _random_observations(batch: int, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randint(0, 3, (batch, 3, n, n), generator=g).to(torch.uint8)
    obs[:, 2] = torch.randint(0, 3, (batch, n, n), generator=g).to(torch.uint8)
    own = torch.randint(0, n * n, (batch,), generator=g)
    own[:4] = torch.tensor([0, n - 1, n * n - n, n * n - 1])  # the four corners: most of the window off-map
    obs[:, 2].reshape(batch, -1)[torch.arange(batch), own] = 3
    mask = torch.ones(batch, 10, dtype=torch.int8)
    mask[:, 3] = 0
    return obs, mask


@pytest.mark.parametrize("n", [12, 13, 50])
def test_compact_actor_equals_the_per_sample_reference(n: int) -> None:
    torch.manual_seed(n)
    actor = CompactActor(n)
    obs, mask = _random_observations(48, n, seed=n)
    with torch.no_grad():
        ref = _reference_compact_logits(actor, obs, mask)
        new = actor(obs, mask)
        split = actor.forward_encoded(actor.encode(obs), mask)  # what the trainer runs per minibatch
    assert torch.allclose(new, ref, rtol=1e-5, atol=1e-6)
    assert torch.equal(new, split)


def test_compact_actor_outputs_equal_the_reference_encoding() -> None:
    """The compact actor's table-lookup encoding against the reference one (the previous release's
    shipped policies were compact; seeded weights stand in for them)."""
    torch.manual_seed(3)
    actors = [build_actor("compact", 50) for _ in range(2)]
    obs, mask = _random_observations(32, 50, seed=1)
    with torch.no_grad():
        for actor in actors:
            ref, new = _reference_compact_logits(actor, obs, mask), actor(obs, mask)
            assert torch.allclose(new, ref, rtol=1e-5, atol=1e-4)
            assert torch.equal(new.argmax(-1), ref.argmax(-1))


def test_compact_critic_one_hot_by_table_equals_one_hot() -> None:
    from explore_viz.learn.networks import CompactCritic

    torch.manual_seed(0)
    critic = CompactCritic(12, 1, 4)
    state = torch.randint(0, 8, (16, 3, 12, 12), dtype=torch.uint8)  # values above 4 clamp to 4
    v = critic.n_state_values
    onehot = torch.nn.functional.one_hot(state.long().clamp(max=v - 1), v).permute(0, 1, 4, 2, 3).flatten(1, 2).float()
    with torch.no_grad():
        ref = critic.head(torch.relu(critic.fc2(torch.relu(critic.fc1(critic.conv(onehot))))))
        assert torch.allclose(critic(state), ref, rtol=1e-5, atol=1e-6)


def test_device_names() -> None:
    from explore_viz.learn.encoding import resolve_device

    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto") == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="--device must be one of auto, cpu, cuda"):
        resolve_device("gpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="--device cuda: no CUDA device"):
            resolve_device("cuda")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device (not exercised here)")
def test_trainer_on_cuda_matches_its_own_rerun() -> None:
    runs = []
    for _ in range(2):
        h = Happo(HappoConfig(num_envs=2), SMALL, seed=3, threads=1, device="cuda")
        h.iteration()
        assert all(p.device.type == "cuda" for p in h.actors[0].parameters())
        runs.append(h.iteration()["ep_return"])
    assert runs[0] == runs[1] or (math.isnan(runs[0]) and math.isnan(runs[1]))


def test_update_reuses_the_rollout_encodings_bit_for_bit() -> None:
    """The actors' encodings kept by collect() (one BFS per sample) train exactly as re-encoding."""
    cfg = HappoConfig(arch="geodesic_small", num_envs=2, ppo_epochs=2, critic_epochs=2, actor_minibatches=2)
    runs = []
    for keep in (True, False):
        h = Happo(cfg, SMALL, seed=0, threads=1)
        batch = h.collect()
        assert ("encoded" in batch) and batch["encoded"][0].shape[0] == 10 * 2 * 2
        if not keep:
            del batch["encoded"]
        h.train_on(batch)
        runs.append(h)
    for x, y in zip(runs[0].actors + [runs[0].critic], runs[1].actors + [runs[1].critic]):
        for p, q in zip(x.parameters(), y.parameters()):
            assert torch.equal(p, q)


def test_rollouts_give_an_actor_with_memory_its_clock() -> None:
    """assigned_small's kept encodings end with the comm clock of memory.py: the step's phase and
    the steps since the agent's own last comm, as its sampled actions make them."""
    from explore_viz.learn.memory import CLOCK_CAP, COMM_PHASES, MEMORY_SIZE

    cfg = HappoConfig(arch="assigned_small", num_envs=2, ppo_epochs=1, critic_epochs=1, actor_minibatches=1)
    h = Happo(cfg, SMALL, seed=0, threads=1)
    batch = h.collect()
    T, B, N = batch["actions"].shape
    clock = batch["encoded"][1][:, -MEMORY_SIZE:].reshape(T, B, N, MEMORY_SIZE).numpy()
    since = np.full((B, N), CLOCK_CAP)
    for t in range(T):
        assert (clock[t, :, :, t % COMM_PHASES] == 1).all() and clock[t, :, :, :COMM_PHASES].sum() == B * N
        assert np.array_equal(clock[t, :, :, COMM_PHASES:].argmax(-1), since)
        since = np.where(batch["actions"][t] == 9, 0, np.minimum(since + 1, CLOCK_CAP))
    assert (batch["actions"] == 9).any()  # the clock was exercised
    h.train_on(batch)
    del batch["encoded"]
    with pytest.raises(ValueError, match="memory"):
        h.train_on(batch)


def test_bench_train_defaults_are_the_next_training_command() -> None:
    import inspect

    from explore_viz.learn.bench import NEXT_TRAINING, bench_train, next_training_command

    defaults = {k: p.default for k, p in inspect.signature(bench_train).parameters.items()}
    assert all(defaults[k] == v for k, v in NEXT_TRAINING.items())
    command = next_training_command(2)
    assert command.startswith("explore-viz train --case 2 --arch assigned_small") and "--ppo-epochs 2" in command
    assert HappoConfig().ppo_epochs == 5  # the paper's default stays HappoConfig's


def test_env_override_of_a_string_field() -> None:
    from explore_viz.env.config import parse_env_overrides

    assert parse_env_overrides(["arena_generator=mix"]) == {"arena_generator": "mix"}  # was "expected str"
    with pytest.raises(ValueError, match="arena_generator"):
        EnvConfig().replace(**parse_env_overrides(["arena_generator=mazes"]))

"""The learner's parts, each against hand-worked cases."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from agent.best_target import BestTargetRule, collapse_threshold
from agent.config import BestTargetConfig, DQNConfig, ExplorationConfig, preset
from agent.dqn import DQN, resolve_device, td_targets
from agent.network import MaxPool2x2, QNetwork
from agent.preprocess import FrameStack, ObservationConfig, Preprocessor, to_gray
from agent.replay import Batch, ReplayBuffer
from robot_bridge.errors import UserError
from robot_bridge.tomlconfig import ConfigError


def test_td_targets_on_hand_made_transitions():
    rewards = torch.tensor([10.0, -20.0, 0.0])
    terminals = torch.tensor([0.0, 1.0, 0.0])
    next_target = torch.tensor([[1.0, 3.0, 2.0, 0.0], [5.0, 5.0, 5.0, 5.0], [-1.0, -2.0, -3.0, -4.0]])
    y = td_targets(rewards, terminals, next_target, gamma=0.5)
    assert y.tolist() == [10.0 + 0.5 * 3.0, -20.0, 0.0 + 0.5 * -1.0]
    next_online = torch.tensor([[0.0, 0.0, 9.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    double = td_targets(rewards, terminals, next_target, gamma=0.5, next_q_online=next_online)
    assert double.tolist() == [10.0 + 0.5 * 2.0, -20.0, 0.0 + 0.5 * -4.0]


def test_an_equalised_frame_is_the_same_under_any_exposure_that_keeps_gray_levels_apart():
    from sim import RoadEnv
    from sim.randomization import Conditions

    equalize = Preprocessor(ObservationConfig(equalize=True), (30, 50, 3))
    plain = Preprocessor(ObservationConfig(), (30, 50, 3))
    env = RoadEnv()
    env.reset(seed=0)
    reference = env.sim.images()
    for conditions in (Conditions(brightness=1.4), Conditions(gamma=1.6), Conditions(contrast=0.6), Conditions(brightness=0.6, gamma=0.7)):
        env.sim.set_conditions(0, conditions)
        exposed = env.sim.images()
        assert not np.array_equal(plain(exposed), plain(reference))
        assert np.array_equal(equalize(exposed), equalize(reference))


def test_gray_matches_opencv_and_stacks_start_with_copies():
    import cv2

    rgb = np.random.default_rng(0).integers(0, 256, (2, 30, 50, 3), dtype=np.uint8)
    expected = np.stack([cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) for image in rgb])
    assert np.abs(to_gray(rgb).astype(int) - expected).max() <= 1
    resized = Preprocessor(ObservationConfig(height=15, width=25), (30, 50, 3))(rgb)
    assert resized.shape == (2, 15, 25)
    stack = FrameStack(2, 3, (1, 1))
    stack.reset(np.array([[[1]], [[2]]], np.uint8))
    stack.push(np.array([[[3]], [[4]]], np.uint8))
    stack.reset(np.array([[[9]]], np.uint8), np.array([1]))
    assert stack.stack[:, :, 0, 0].tolist() == [[1, 1, 3], [9, 9, 9]]


def _frame(value):
    return np.full((1, 2, 2), value, np.uint8)


def test_replay_stacks_never_cross_a_restart():
    buffer = ReplayBuffer(capacity=64, num_streams=1, frame_shape=(2, 2), frame_stack=3, seed=0)
    buffer.start(_frame(1))
    # Episode A: frames 1, 2, 3, terminal frame 4. Episode B starts with frame 10.
    for frame, terminal in ((2, False), (3, False), (4, True)):
        done = np.array([terminal])
        buffer.add(np.array([0]), np.array([1.0]), done, _frame(frame), done, _frame(10))
    buffer.add(np.array([1]), np.array([2.0]), np.array([False]), _frame(11), np.array([False]), _frame(0))
    stacks = {}
    for _ in range(50):
        batch = buffer.sample(8)
        for obs, nxt, term in zip(batch.observations[:, :, 0, 0], batch.next_observations[:, :, 0, 0], batch.terminals):
            stacks[tuple(obs)] = (tuple(nxt), term)
    assert stacks == {
        (1, 1, 1): ((1, 1, 2), 0.0),
        (1, 1, 2): ((1, 2, 3), 0.0),
        (1, 2, 3): ((2, 3, 4), 1.0),  # into the terminal frame
        (10, 10, 10): ((10, 10, 11), 0.0),  # a restart repeats its first frame, never frame 4
    }
    assert len(buffer) == 4


def test_replay_n_step_returns_stop_at_episode_ends_and_the_newest_frame():
    buffer = ReplayBuffer(capacity=64, num_streams=1, frame_shape=(2, 2), frame_stack=1, seed=0)
    buffer.start(_frame(1))
    # Episode A: frames 1-4, rewards 1, 2, 4; terminated into frame 4. Episode B: frames 10-13,
    # rewards 8, 16, truncated into frame 12; episode C: frame 13, reward 32 into the newest frame 14.
    for frame, reward, terminated, done in ((2, 1, False, False), (3, 2, False, False), (4, 4, True, True),
                                            (11, 8, False, False), (12, 16, False, True), (14, 32, False, False)):  # fmt: skip
        buffer.add(np.array([0]), np.array([reward]), np.array([terminated]), _frame(frame), np.array([done]), _frame(10 if frame == 4 else 13))
    seen = {}
    for _ in range(50):
        batch = buffer.sample(8, n_step=3, gamma=0.5)
        for obs, reward, nxt, term, steps in zip(batch.observations[:, 0, 0, 0], batch.rewards, batch.next_observations[:, 0, 0, 0],
                                                 batch.terminals, batch.steps):  # fmt: skip
            seen[int(obs)] = (float(reward), int(nxt), float(term), float(steps))
    assert seen == {
        1: (1 + 0.5 * 2 + 0.25 * 4, 4, 1.0, 3.0),
        2: (2 + 0.5 * 4, 4, 1.0, 2.0),  # the terminal step ends the sum
        3: (4.0, 4, 1.0, 1.0),
        10: (8 + 0.5 * 16, 12, 0.0, 2.0),  # truncated: bootstrap from the last frame, two steps on
        11: (16.0, 12, 0.0, 1.0),
        13: (32.0, 14, 0.0, 1.0),  # the newest frame has no action yet
    }
    one_step = buffer.sample(8)
    assert one_step.steps is None


def test_td_targets_discount_by_the_steps_of_an_n_step_return():
    rewards, terminals = torch.tensor([1.0, 1.0]), torch.tensor([0.0, 0.0])
    next_target = torch.tensor([[2.0, 4.0], [2.0, 4.0]])
    y = td_targets(rewards, terminals, next_target, gamma=0.5, steps=torch.tensor([1.0, 3.0]))
    assert y.tolist() == [1.0 + 0.5 * 4, 1.0 + 0.125 * 4]


def test_replay_wraps_around_without_mixing_old_frames():
    buffer = ReplayBuffer(capacity=20, num_streams=2, frame_shape=(2, 2), frame_stack=4, seed=1)
    buffer.start(np.concatenate([_frame(0), _frame(100)]))
    for t in range(1, 60):
        frames = np.concatenate([_frame(t), _frame(100 + t)])
        no = np.zeros(2, bool)
        buffer.add(np.zeros(2, int), np.zeros(2), no, frames, no, frames)
    batch = buffer.sample(256)
    obs = batch.observations[:, :, 0, 0].astype(int)
    assert (np.diff(obs, axis=1) == 1).all()  # consecutive frames of one stream, none overwritten
    assert (batch.next_observations[:, -1, 0, 0].astype(int) == obs[:, -1] + 1).all()


@pytest.mark.parametrize("k", [1, 4])
def test_replay_stacks_hold_each_pixel_and_come_channels_last(k):
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (50, 3, 5), dtype=np.uint8)  # no two alike: a stack's last frame names its step
    buffer = ReplayBuffer(capacity=100, num_streams=1, frame_shape=(3, 5), frame_stack=k, seed=0)
    buffer.start(frames[:1])
    no = np.zeros(1, bool)
    for t in range(1, 50):
        buffer.add(np.zeros(1, int), np.zeros(1), no, frames[t : t + 1], no, frames[t : t + 1])
    batch = buffer.sample(64)
    for stack, next_stack in zip(batch.observations, batch.next_observations):
        t = next(i for i in range(50) if np.array_equal(frames[i], stack[-1]))
        assert np.array_equal(stack, frames[[max(t + j, 0) for j in range(1 - k, 1)]])
        assert np.array_equal(next_stack, frames[[max(t + 1 + j, 0) for j in range(1 - k, 1)]])
    # The layout the learner's convolutions take on CPU, so no copy is made before them.
    assert torch.from_numpy(batch.observations).is_contiguous(memory_format=torch.channels_last)


def test_replay_memory_at_the_papers_size():
    buffer = ReplayBuffer(capacity=100_000, num_streams=1, frame_shape=(30, 50), frame_stack=4)
    assert buffer.nbytes < 250e6


def test_replay_save_and_load(tmp_path):
    buffer = ReplayBuffer(capacity=40, num_streams=2, frame_shape=(2, 2), frame_stack=2, seed=3)
    buffer.start(np.concatenate([_frame(1), _frame(2)]))
    no = np.zeros(2, bool)
    buffer.add(np.array([1, 2]), np.array([0.5, 1.5]), no, np.concatenate([_frame(3), _frame(4)]), no, np.zeros((2, 2, 2), np.uint8))
    buffer.save(tmp_path / "replay.npz")
    copy = ReplayBuffer(capacity=40, num_streams=2, frame_shape=(2, 2), frame_stack=2, seed=99)
    copy.load(tmp_path / "replay.npz")
    a, b = buffer.sample(16), copy.sample(16)
    assert np.array_equal(a.observations, b.observations) and np.array_equal(a.actions, b.actions)


def test_best_target_rule_on_a_scripted_score_sequence():
    rule = BestTargetRule(BestTargetConfig(ratio=0.3))
    scores = [100, 200, 150, 61, 59, 210, 63, 62.9, -5]
    decisions = [rule.decide(s) for s in scores]
    assert decisions == ["new-best", "new-best", "keep", "keep", "restore", "new-best", "keep", "restore", "restore"]
    previous = BestTargetRule(BestTargetConfig(rule="previous-fraction", ratio=0.5))
    assert [previous.decide(s) for s in [100, 60, 29, 40]] == ["new-best", "keep", "restore", "keep"]


def test_collapse_threshold_handles_negative_scores():
    assert collapse_threshold(200.0, 0.3) == pytest.approx(60.0)
    assert collapse_threshold(-100.0, 0.3) == pytest.approx(-170.0)  # far worse than a bad best
    assert collapse_threshold(0.0, 0.3) == 0.0


@pytest.mark.parametrize("method, restores", [("best-target", True), ("original", False)])
def test_a_collapse_restores_the_best_network_as_target_only_for_best_target(method, restores):
    torch.manual_seed(0)
    agent = DQN(DQNConfig(method=method), (4, 30, 50), torch.device("cpu"), bf16=False)
    agent.after_evaluation(1000.0)
    best = {k: v.clone() for k, v in agent.online.state_dict().items()}
    for p in agent.online.parameters():  # the online network drifts; then the target follows it
        p.data.add_(1.0)
    agent.sync_target()
    decision = agent.after_evaluation(100.0)
    target = agent.target.state_dict()
    same = all(torch.equal(target[k], best[k]) for k in best)
    assert same == restores and decision == ("restore" if restores else "keep")
    assert not torch.equal(agent.online.state_dict()["head.0.weight"], best["head.0.weight"])


CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=CUDA)])
def test_loss_falls_on_a_fixed_batch(device):
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    agent = DQN(DQNConfig(learning_rate=1e-3, target_update_interval=10**9), (4, 30, 50), torch.device(device))
    batch = _random_batch(rng)
    first = agent.update(batch).item()
    for _ in range(60):
        last = agent.update(batch).item()
    assert last < 0.2 * first


@pytest.mark.parametrize("double_dqn", [False, True])
def test_the_loss_and_its_gradient_are_the_td_errors_of_the_online_q_values(double_dqn):
    torch.manual_seed(0)
    agent = DQN(DQNConfig(double_dqn=double_dqn, loss="huber", reward_scale=0.1, gamma=0.9), (4, 30, 50), torch.device("cpu"), bf16=False)
    with torch.no_grad():  # a target unlike the online network, so that the argmax's network matters
        for parameter in agent.target.parameters():
            parameter.add_(0.05 * torch.randn_like(parameter))
    batch = _random_batch(np.random.default_rng(1))
    obs, next_obs = torch.from_numpy(batch.observations), torch.from_numpy(batch.next_observations)
    with torch.no_grad():
        next_target = agent.target(next_obs)
        chooser = agent.online(next_obs) if double_dqn else next_target
        best_next = next_target.gather(1, chooser.argmax(dim=1, keepdim=True)).squeeze(1)
    y = 0.1 * torch.from_numpy(batch.rewards) + 0.9 * (1 - torch.from_numpy(batch.terminals)) * best_next
    q = agent.online(obs).gather(1, torch.from_numpy(batch.actions).unsqueeze(1)).squeeze(1)
    expected = torch.nn.functional.smooth_l1_loss(q, y)
    expected_gradients = torch.autograd.grad(expected, list(agent.online.parameters()))

    loss = agent.loss(batch)
    gradients = torch.autograd.grad(loss, list(agent.online.parameters()))
    torch.testing.assert_close(loss, expected, rtol=1e-5, atol=1e-7)
    for gradient, expected_gradient in zip(gradients, expected_gradients):
        torch.testing.assert_close(gradient, expected_gradient, rtol=1e-4, atol=1e-7)


def _random_batch(rng: np.random.Generator) -> Batch:
    return Batch(
        observations=rng.integers(0, 256, (32, 4, 30, 50), dtype=np.uint8),
        actions=rng.integers(0, 4, 32),
        rewards=rng.choice([10.0, 0.0, -20.0], 32).astype(np.float32),
        terminals=(rng.random(32) < 0.2).astype(np.float32),
        next_observations=rng.integers(0, 256, (32, 4, 30, 50), dtype=np.uint8),
    )


def test_the_target_is_copied_every_c_updates_and_every_slow_c_from_the_switch_step():
    config = DQNConfig(target_update_interval=3, slow_target_from_step=100, slow_target_update_interval=5)
    assert [config.target_update_interval_at(step) for step in (0, 99, 100, 10**6)] == [3, 3, 5, 5]
    assert DQNConfig(target_update_interval=3).target_update_interval_at(10**6) == 3  # 0: never slower
    torch.manual_seed(0)
    agent = DQN(config, (4, 30, 50), torch.device("cpu"), bf16=False)
    batch = _random_batch(np.random.default_rng(0))
    copied = []
    for env_step in [10 * i for i in range(8)] + [100 + 10 * i for i in range(8)]:
        agent.update(batch, env_step)
        online, target = agent.online.state_dict(), agent.target.state_dict()
        if all(torch.equal(online[k], target[k]) for k in online):
            copied.append(agent.updates)
    assert copied == [3, 6, 10, 15]  # every 3 updates before env step 100, every 5 from update 9 there on


PAGE_FAULTS = """
import json, resource
import torch
from agent.allocator import keep_freed_memory
from agent.network import QNetwork
torch.manual_seed(0)
network = QNetwork(4, 30, 50)
frames = torch.randint(0, 256, (32, 4, 30, 50), dtype=torch.uint8)
def faults_per_pass():
    for _ in range(5):
        network(frames).square().mean().backward()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(20):
        network(frames).square().mean().backward()
    return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 20
default = faults_per_pass()
kept = keep_freed_memory()
print(json.dumps({"default": default, "kept": kept, "after": faults_per_pass()}))
"""


def test_keeping_freed_memory_ends_the_page_faults_of_every_update():
    """Forward and backward passes of the paper's network, batch 32, before and after the
    setting, in a fresh interpreter (training has already made the setting in this one)."""
    measured = []
    for _ in range(3):  # glibc adapts its mmap threshold as blocks are freed: now and then a process never faults
        run = subprocess.run([sys.executable, "-c", PAGE_FAULTS], capture_output=True, text=True)
        assert run.returncode == 0, run.stderr
        faults = json.loads(run.stdout)
        if not faults["kept"]:
            pytest.skip("no glibc mallopt here")
        if faults["default"] > 200:  # glibc handed the activations back to the kernel after every pass
            measured.append(faults)
            if faults["after"] < 0.1 * faults["default"]:
                return
    if not measured:
        pytest.skip(f"glibc kept the activations by itself in three fresh processes ({faults['default']} faults per pass)")
    pytest.fail(f"the setting left most page faults in every process that had them: {measured}")


def test_the_updates_bf16_q_values_agree_with_fp32():
    """The update's own arithmetic on AMX CPUs (the learner's layout and autocast, its target
    network held in bf16) against fp32. Tolerance: 0.05 + 3 % of |Q| on a trained-scale network
    (Q about 100)."""
    torch.manual_seed(0)
    agent = DQN(DQNConfig(), (4, 30, 50), torch.device("cpu"), bf16=True)
    with torch.no_grad():
        agent.online.head[2].bias.add_(100.0)
    agent.sync_target()
    frames = np.random.default_rng(0).integers(0, 256, (64, 4, 30, 50), dtype=np.uint8)
    fp32 = agent.q_values(frames)  # the same layout in fp32 (checked against NCHW below)
    with torch.no_grad(), agent._autocast():
        online, target = agent.online(agent._tensor(frames)), agent.target(agent._tensor(frames))
    for q in (online, target):
        assert q.dtype == torch.float32
        assert ((fp32 - q).abs() <= 0.05 + 0.03 * fp32.abs()).all()
        assert not torch.equal(fp32, q)  # bf16 did run


def test_actions_are_chosen_in_fp32_even_where_the_update_runs_in_bf16():
    torch.manual_seed(0)
    agent = DQN(DQNConfig(), (4, 30, 50), torch.device("cpu"), bf16=True)
    network = QNetwork(4, 30, 50)  # fp32, NCHW: the arithmetic of the exported model
    network.load_state_dict(agent.online.state_dict())
    frames = np.random.default_rng(0).integers(0, 256, (64, 4, 30, 50), dtype=np.uint8)
    with torch.no_grad():
        expected = network(torch.from_numpy(frames))
    assert torch.allclose(agent.q_values(frames), expected, rtol=0, atol=1e-5)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
@pytest.mark.parametrize("memory_format", [torch.contiguous_format, torch.channels_last])
def test_pooling_without_indices_gives_max_pool2d_exactly(dtype, memory_format):
    """Ties (many, from quantised values) and NaN included, odd and even sizes, layout kept."""
    for shape in ((32, 32, 23, 43), (16, 32, 22, 42)):
        x = (torch.randint(-3, 4, shape, generator=torch.Generator().manual_seed(0)) / 2).to(dtype)
        x[0, 0, 0, 0] = float("nan")
        x = x.contiguous(memory_format=memory_format)
        with torch.no_grad():
            pooled, reference = MaxPool2x2()(x), torch.nn.functional.max_pool2d(x, 2)
        assert torch.equal(pooled.nan_to_num(9.0), reference.nan_to_num(9.0)) and pooled.isnan().sum() == 1
        assert pooled.is_contiguous(memory_format=memory_format)


def test_target_q_values_equal_the_online_networks_on_the_same_weights():
    network = QNetwork(4, 30, 50)
    frames = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (32, 4, 30, 50), dtype=np.uint8))
    with torch.no_grad():
        without_gradient = network(frames)
    assert torch.equal(network(frames).detach(), without_gradient)


def test_network_input_follows_the_camera_and_rejects_tiny_images():
    assert QNetwork(2, 60, 100)(torch.zeros(1, 2, 60, 100, dtype=torch.uint8)).shape == (1, 4)
    with pytest.raises(ValueError, match="too small"):
        QNetwork(4, 20, 20)


@pytest.mark.parametrize("height, width, used", [(30, 50, (29, 49)), (31, 51, (29, 49)), (40, 37, (37, 37))])
def test_the_network_reads_exactly_the_pixels_that_reach_its_output(height, width, used):
    torch.manual_seed(0)
    network = QNetwork(4, height, width)
    assert (network.used_height, network.used_width) == used
    reading_all = QNetwork(4, height, width)
    reading_all.load_state_dict(network.state_dict())
    reading_all.used_height, reading_all.used_width = height, width
    frames = torch.rand(3, 4, height, width, requires_grad=True)
    q = reading_all(frames)
    q.sum().backward()
    reached = frames.grad.abs().sum(dim=(0, 1)) > 0
    rows, columns = reached.any(dim=1).nonzero().max().item() + 1, reached.any(dim=0).nonzero().max().item() + 1
    assert (rows, columns) == used
    torch.testing.assert_close(network(frames.detach()), q.detach(), rtol=1e-5, atol=1e-6)


def test_exploration_schedules_and_presets():
    assert ExplorationConfig().at(123456) == 0.2
    linear = ExplorationConfig(schedule="linear", start=1.0, end=0.1, decay_steps=100)
    assert [linear.at(s) for s in (0, 50, 100, 1000)] == pytest.approx([1.0, 0.55, 0.1, 0.1])
    paper = preset("paper")
    assert (paper.dqn.buffer_size, paper.dqn.gamma, paper.dqn.batch_size, paper.dqn.learning_starts) == (100_000, 0.99, 32, 10_000)
    assert paper.dqn.exploration.epsilon == 0.2 and paper.evaluation.interval == 5000 and paper.evaluation.steps == 5000
    assert paper.sim.reward.progress_per_m == 0.0 and not paper.dqn.double_dqn
    with pytest.raises(ConfigError, match="preset"):
        preset("turbo")
    with pytest.raises(ConfigError, match="dqn.gamma"):
        preset("paper", {"dqn": {"gamma": 1.5}})
    with pytest.raises(ConfigError, match="dqn.slow_target_update_interval: must be at least 1, got 0"):
        preset("fast", {"dqn": {"slow_target_update_interval": 0}})
    with pytest.raises(ConfigError, match="dqn.slow_target_from_step: must be zero or positive, got -1"):
        preset("fast", {"dqn": {"slow_target_from_step": -1}})
    for frame_stack in (0, 513):
        with pytest.raises(ConfigError, match=f"observation.frame_stack: must be from 1 to 512, got {frame_stack}"):
            preset("paper", {"observation": {"frame_stack": frame_stack}})


@pytest.mark.parametrize("name, message", [("tpu", "unknown torch device 'tpu'"), ("mps", "the learner runs on cpu or cuda")])
def test_a_device_the_learner_cannot_use_is_a_user_error(name, message):
    with pytest.raises(UserError, match=message):
        resolve_device(name)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA GPU")
def test_asking_for_cuda_without_a_gpu_is_a_user_error():
    with pytest.raises(UserError, match="torch sees no CUDA GPU"):
        resolve_device("cuda")
    assert resolve_device("auto") == torch.device("cpu")


def test_random_shift_moves_each_stack_as_a_whole_and_repeats_its_edges():
    from agent.dqn import random_shift

    torch.manual_seed(0)
    frames = torch.arange(64 * 2 * 6 * 7, dtype=torch.int64).reshape(64, 2, 6, 7).to(torch.uint8).contiguous(memory_format=torch.channels_last)
    shifted = random_shift(frames, 2)
    assert shifted.shape == frames.shape and shifted.dtype == torch.uint8
    seen = set()
    for original, moved in zip(frames, shifted):
        found = [(dy, dx) for dy in range(-2, 3) for dx in range(-2, 3)
                 if torch.equal(moved, original[:, (torch.arange(6) + dy).clamp(0, 5)][:, :, (torch.arange(7) + dx).clamp(0, 6)])]  # fmt: skip
        assert found, "not a shift of its own stack"
        seen.update(found)
    assert len(seen) > 10  # the shifts vary over the batch

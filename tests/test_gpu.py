"""On a CUDA machine: the agents and the cloth on CUDA beside the CPU simulation, and ManiSkill's
GPU simulation against its CPU one (tests marked gpu_sim, skipped where PhysX's GPU library is
absent). Skipped without CUDA (conftest.py)."""

import pytest
import torch

from ddpp_bench.envs import make_env

pytestmark = pytest.mark.gpu
CUDA = torch.device("cuda")


def rollout(task, sim_backend, actions, num_envs, seed=0):
    env = make_env(task, num_envs=num_envs, seed=seed, sim_backend=sim_backend)
    obs, _ = env.reset()
    rewards, infos, frames = [], [], [obs.cpu()]
    for a in actions:
        obs, r, _, _, info = env.step(a.to(env.unwrapped.device) if sim_backend == "gpu" else a)
        rewards.append(r.float().cpu())
        infos.append({k: v.cpu() for k, v in info.items()})
        frames.append(obs.cpu())
    env.close()
    return torch.stack(rewards), infos, torch.stack(frames)


def on_cuda(tree):
    """A state dict's tensors (nested in dicts) on CUDA."""
    return {k: on_cuda(v) for k, v in tree.items()} if isinstance(tree, dict) else tree.to(CUDA)


def test_kinematics_on_cuda_matches_cpu():
    from ddpp_bench.robots import NextageKinematics

    targets = torch.tensor([[0.30, 0.10, -0.15], [0.35, 0.0, -0.10], [0.25, 0.15, -0.18]], dtype=torch.float64)
    q_cpu, err_cpu, _ = NextageKinematics("cpu").ik(targets, "left", return_error=True)
    q_gpu, err_gpu, _ = NextageKinematics(CUDA).ik(targets.to(CUDA), "left", return_error=True)
    torch.testing.assert_close(q_gpu.cpu(), q_cpu, atol=1e-6, rtol=0)
    assert float(err_gpu.max()) < 1e-4


def test_cuda_agent_trains_beside_the_cpu_simulation(tmp_path):
    """One iteration of FlipCloth-v0 with the agent on CUDA (images rendered on the GPU, moved to
    the CPU simulation's device), then a resume and an evaluation of its checkpoint."""
    from ddpp_bench.agents import DDPPConfig
    from ddpp_bench.config import RunConfig
    from ddpp_bench.evaluate import EvalConfig, evaluate
    from ddpp_bench.training import train

    cfg = RunConfig(task="FlipCloth-v0", algo="duel_ddpp", seed=0, iterations=1, episodes_per_iteration=1,
                    steps_per_episode=2, sim_backend="cpu", device="cuda", out_root=tmp_path,
                    ddpp=DDPPConfig(batch_size=2, num_subproblems=1, min_steps=1, max_steps=2))
    assert len(train(cfg, progress=False)) == 1
    import dataclasses

    assert len(train(dataclasses.replace(cfg, iterations=2, resume=True), progress=False)) == 2
    evaluate(EvalConfig(run=cfg.run_dir, episodes=1))
    assert (cfg.run_dir / "eval.csv").exists()


@pytest.mark.gpu_sim
@pytest.mark.parametrize("task", ["PlanarReach6-v1", "PlanarReach15-v1"])
def test_gpu_reach_matches_cpu(task):
    num_envs, steps = 4, 20
    g = torch.Generator().manual_seed(0)
    actions = [torch.randint(5 * (6 if "6" in task else 15), (num_envs,), generator=g) for _ in range(steps)]
    r_gpu, info_gpu, frames_gpu = rollout(task, "gpu", actions, num_envs)
    for i in range(num_envs):
        # make_env gives batched env i the episode seed seed + i
        r_cpu, info_cpu, frames_cpu = rollout(task, "cpu", [a[i:i + 1] for a in actions], 1, seed=i)
        torch.testing.assert_close(r_gpu[:, i], r_cpu[:, 0], atol=1e-4, rtol=0)
        for a, b in zip(info_gpu, info_cpu):
            torch.testing.assert_close(a["ee_pos"][i], b["ee_pos"][0], atol=1e-5, rtol=0)
        # v1 draws the arm in torch from its joint angles on either backend (CUDA's sin/cos may
        # differ in the last bit, so an edge pixel by one level)
        assert (frames_gpu[:, i].int() - frames_cpu[:, 0].int()).abs().max() <= 1


@pytest.mark.gpu_sim
def test_gpu_cloth_matches_cpu_action_by_action():
    """Like with like: both eager and both drawn as tiles, and every action starts from the CPU
    envs' states, so that float-order differences on CUDA do not compound over actions."""
    num_envs, steps = 3, 4
    kwargs = dict(compile_cloth=False, cloth_drawing="tiles")
    gpu = make_env("FlipCloth-v0", num_envs=num_envs, seed=0, sim_backend="gpu", **kwargs)
    cpus = [make_env("FlipCloth-v0", num_envs=1, seed=i, sim_backend="cpu", **kwargs) for i in range(num_envs)]
    gpu.reset()
    for env in cpus:
        env.reset()
    g = torch.Generator().manual_seed(0)
    try:
        for _ in range(steps):
            for i, env in enumerate(cpus):
                state = {key: on_cuda(value) for key, value in env.unwrapped.get_state_dict().items()}
                gpu.unwrapped.set_state_dict(state, env_idx=torch.tensor([i], device=CUDA))
            actions = torch.randint(36, (num_envs,), generator=g)
            _, r_gpu, _, _, _ = gpu.step(actions.to(CUDA))
            for i, env in enumerate(cpus):
                _, r_cpu, _, _, _ = env.step(actions[i:i + 1])
                torch.testing.assert_close(gpu.unwrapped.cloth.pos[i].cpu(), env.unwrapped.cloth.pos[0],
                                           atol=2e-3, rtol=0)
                # 5 x the red share of 84^2 pixels: a few edge pixels may flip between renderers
                assert abs(float(r_gpu[i]) - float(r_cpu[0])) < 0.05
    finally:
        gpu.close()
        for env in cpus:
            env.close()


@pytest.mark.gpu_sim
def test_gpu_seeded_partial_reset_places_each_cloth_as_its_seed_does():
    gpu = make_env("FlipCloth-v0", num_envs=4, seed=0, sim_backend="gpu", compile_cloth=False)
    gpu.reset()
    gpu.reset(seed=[100, 101, 102, 103], env_idx=torch.tensor([3, 1], device=CUDA))
    for i in (1, 3):
        cpu = make_env("FlipCloth-v0", num_envs=1, seed=100 + i, sim_backend="cpu", compile_cloth=False)
        cpu.reset()
        torch.testing.assert_close(gpu.unwrapped.cloth.pos[i].cpu(), cpu.unwrapped.cloth.pos[0], atol=1e-5, rtol=0)
        cpu.close()
    gpu.close()


@pytest.mark.gpu_sim
def test_gpu_partial_reset_and_thousands_of_envs():
    env = make_env("PlanarReach6-v1", num_envs=1024, seed=0, sim_backend="gpu")
    env.reset()
    for _ in range(5):
        env.step(torch.full((1024,), 4, device=CUDA))  # joint 0 by +0.0875
    moved = env.unwrapped.arm.get_qpos()[:, 0].clone()
    env.reset(env_idx=torch.arange(0, 1024, 2))
    qpos = env.unwrapped.arm.get_qpos()
    assert torch.all(qpos[0::2] == 0)
    torch.testing.assert_close(qpos[1::2, 0], moved[1::2])
    env.close()


@pytest.mark.gpu_sim
def test_gpu_training_seeds_in_lockstep(tmp_path):
    """Two seeds x 5 parallel envs on one GPU batch of 10, agents on CUDA: a full iteration each."""
    from ddpp_bench.agents import DDPPConfig
    from ddpp_bench.config import RunConfig
    from ddpp_bench.training import train_seeds

    cfgs = [RunConfig(task="PlanarReach6-v1", algo="duel_ddpp", seed=s, iterations=1, num_envs=5,
                      sim_backend="gpu", device="cuda", out_root=tmp_path,
                      ddpp=DDPPConfig(batch_size=8, min_steps=2, max_steps=4)) for s in (0, 1)]
    rows = train_seeds(cfgs, progress=False)
    assert [len(r) for r in rows] == [1, 1] and all(r[0]["samples"] == 150 for r in rows)
    assert all(r[0]["gradient_steps"] >= 5 * 2 for r in rows)  # N = 1 sub-problem per episode, >= min_steps

"""ManiSkill's GPU backend: the same results as the CPU backend (skipped without CUDA)."""

import pytest
import torch

from ddpp_bench.envs import make_env

pytestmark = pytest.mark.gpu
GPU_TASKS = ["PlanarReach6-v1", "PlanarReach15-v1", "FlipCloth-v0"]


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


@pytest.mark.parametrize("task", GPU_TASKS)
def test_gpu_matches_cpu(task):
    num_envs, steps = 4, 6 if task.startswith("FlipCloth") else 20
    probe = make_env(task, sim_backend="cpu")
    num_actions = probe.num_actions
    probe.close()
    g = torch.Generator().manual_seed(0)
    actions = [torch.randint(num_actions, (num_envs,), generator=g) for _ in range(steps)]
    r_gpu, info_gpu, frames_gpu = rollout(task, "gpu", actions, num_envs)
    for i in range(num_envs):
        # make_env gives batched env i the episode seed seed + i
        r_cpu, info_cpu, frames_cpu = rollout(task, "cpu", [a[i:i + 1] for a in actions], 1, seed=i)
        tol = 1e-4 if task.startswith("PlanarReach") else 2e-2  # cloth: float order differs on CUDA
        torch.testing.assert_close(r_gpu[:, i], r_cpu[:, 0], atol=tol, rtol=0)
        if "ee_pos" in info_cpu[0]:
            for a, b in zip(info_gpu, info_cpu):
                torch.testing.assert_close(a["ee_pos"][i], b["ee_pos"][0], atol=1e-5, rtol=0)
        # Renderers differ (GPU vs lavapipe): compare images loosely.
        diff = (frames_gpu[:, i].float() - frames_cpu[:, 0].float()).abs().mean()
        assert diff < 8.0, diff


def test_gpu_partial_reset_and_thousands_of_envs():
    env = make_env("PlanarReach6-v1", num_envs=1024, seed=0, sim_backend="gpu")
    env.reset()
    device = env.unwrapped.device
    for _ in range(5):
        env.step(torch.full((1024,), 4, device=device))  # joint 0 by +0.0875
    moved = env.unwrapped.arm.get_qpos()[:, 0].clone()
    env.reset(env_idx=torch.arange(0, 1024, 2))
    qpos = env.unwrapped.arm.get_qpos()
    assert torch.all(qpos[0::2] == 0)
    torch.testing.assert_close(qpos[1::2, 0], moved[1::2])
    env.close()


def test_gpu_training_seeds_in_lockstep(tmp_path):
    """Two seeds x 5 parallel envs on one GPU batch of 10, agents on CUDA: a full iteration each."""
    from ddpp_bench.agents import DDPPConfig
    from ddpp_bench.config import RunConfig
    from ddpp_bench.run import train_seeds

    cfgs = [RunConfig(task="PlanarReach6-v1", algo="duel_ddpp", seed=s, iterations=1, num_envs=5,
                      sim_backend="gpu", device="cuda", out_root=tmp_path,
                      ddpp=DDPPConfig(batch_size=8, min_steps=2, max_steps=4)) for s in (0, 1)]
    rows = train_seeds(cfgs, progress=False)
    assert [len(r) for r in rows] == [1, 1] and all(r[0]["samples"] == 150 for r in rows)
    assert all(r[0]["gradient_steps"] >= 5 * 2 for r in rows)  # N = 1 sub-problem per episode, >= min_steps

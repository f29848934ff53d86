"""The CUDA paths, checked on the CPU: torch's "meta" device stands in for an accelerator (a host
read of a meta tensor raises, as a device mismatch would), a fake articulation has ManiSkill
3.0.1's GPU setter semantics, and the backend choices are pure functions."""

import numpy as np
import pytest
import torch

from ddpp_bench.agents import DDPPConfig, make_agent
from ddpp_bench.cloth import Cloth, ClothConfig
from ddpp_bench.robots import NextageKinematics
from ddpp_bench.run_folder import read_checkpoint
from ddpp_bench.task_env import (GPU_SIM_MIN_ENVS, BackendUnavailable, _agent_obs, physx_gpu_library,
                                 render_backend, resolve_backend)
from ddpp_bench.tasks import PlanarReachEnv
from ddpp_bench.tasks.common import DiscreteTaskEnv, validate_discrete_actions
from ddpp_bench.tasks.planar_reach import draw_segments, planar_joint_positions
from mani_skill.envs.utils.randomization.batched_rng import BatchedRNG

META = torch.device("meta")


def test_kinematics_builds_and_solves_on_another_device():
    kin = NextageKinematics(device=META)
    chain = kin._chain["LARM"]
    assert {t.device for t in (chain.R0, chain.t, chain.axis, chain.K, chain.R_end)} == {META}
    p_tip, R_tip, axes, origins = chain.fk(torch.zeros(3, 7, dtype=torch.float64, device=META))
    assert p_tip.device == META and p_tip.shape == (3, 3) and axes.shape == (3, 7, 3)  # chest + 6 arm joints


def test_kinematics_on_cpu_unchanged_by_the_host_constants():
    kin = NextageKinematics()
    q = torch.tensor([[0.1, -0.2, -1.5, 0.3, 0.2, 0.0]], dtype=torch.float64)
    ours, _, _, _ = kin._chain["LARM"].fk(torch.cat([torch.zeros(1, 1, dtype=torch.float64), q], 1))
    torch.testing.assert_close(ours, kin.fk(q, "left")[:, :3, 3], atol=1e-12, rtol=0)


class GpuSetterArticulation:
    """ManiSkill 3.0.1's GPU qpos/qvel setters: during a reset they write the rows of the reset
    mask only, so they take exactly that many rows."""

    def __init__(self, num_envs: int, dof: int, reset_mask: torch.Tensor):
        self.qpos = torch.full((num_envs, dof), 0.5)
        self.qvel = torch.full((num_envs, dof), 0.5)
        self.mask = reset_mask

    def get_qpos(self):
        return self.qpos

    def _write(self, buffer, rows):
        assert rows.shape == (int(self.mask.sum()), buffer.shape[1]), rows.shape
        buffer[self.mask] = rows

    def set_qpos(self, rows):
        self._write(self.qpos, rows)

    def set_qvel(self, rows):
        self._write(self.qvel, rows)


def test_planar_reach_partial_reset_writes_the_reset_rows_only():
    env = PlanarReachEnv.__new__(PlanarReachEnv)  # no scene: only what _initialize_episode touches
    env_idx = torch.tensor([3, 0])
    mask = torch.zeros(4, dtype=torch.bool)
    mask[env_idx] = True
    env.n_links, env.device, env.arm = 6, torch.device("cpu"), GpuSetterArticulation(4, 6, mask)
    env._initialize_episode(env_idx, {})  # what the GPU backend does
    assert torch.all(env.arm.qpos[mask] == 0) and torch.all(env.arm.qvel[mask] == 0)
    assert torch.all(env.arm.qpos[~mask] == 0.5)


def rng_holder(num_envs: int) -> DiscreteTaskEnv:
    """A task without a scene: the attributes that ``_set_episode_rng`` reads and writes."""
    env = PlanarReachEnv.__new__(PlanarReachEnv)
    env.num_envs, env._batched_episode_rng = num_envs, None
    return env


def test_seeded_partial_reset_reseeds_only_the_reset_envs():
    env = rng_holder(4)
    env._set_episode_rng([10, 11, 12, 13], torch.arange(4))  # the first, full, reset
    untouched = [env._batched_episode_rng[i] for i in (1, 3)]
    env._set_episode_rng([22, 20], torch.tensor([2, 0]))  # env 2 gets seed 22, env 0 seed 20
    rngs = env._batched_episode_rng
    assert isinstance(rngs, BatchedRNG) and rngs.batch_size == 4
    assert list(env._episode_seed) == [20, 11, 22, 13]
    assert [rngs[1], rngs[3]] == untouched
    for env_id, seed in ((0, 20), (2, 22)):
        assert rngs[env_id].uniform() == np.random.RandomState(seed).uniform()


def test_cloth_reset_places_unsorted_envs_in_their_rows():
    cloth = Cloth(ClothConfig(resolution=4), num_envs=3)
    centres = torch.tensor([[0.3, 0.1], [-0.2, 0.0]])
    cloth.reset(env_idx=torch.tensor([2, 0]), center_xy=centres)
    torch.testing.assert_close(cloth.pos[2, :, :2].mean(0), centres[0])
    torch.testing.assert_close(cloth.pos[0, :, :2].mean(0), centres[1])
    torch.testing.assert_close(cloth.pos[1, :, :2].mean(0), torch.zeros(2), atol=1e-6, rtol=0)


def test_step_pieces_read_nothing_back_from_the_device():
    """Each of these raised (Tensor.item() on meta) where a step synchronised with the host."""
    validate_discrete_actions(torch.zeros(4, dtype=torch.long, device=META), 30, 4, META)
    points = planar_joint_positions(torch.zeros(4, 6, device=META))
    assert draw_segments(points, 84, 40.0, 2.0, 1 / 6).shape == (4, 84, 84)
    cloth = Cloth(ClothConfig(resolution=4), num_envs=2, device=META)
    cloth.grasp(torch.tensor([True, False], device=META), torch.tensor([3, 5], device=META))
    cloth._substep(torch.zeros(2, 3, device=META))
    cloth.release()


def test_drawing_window_from_the_link_length_draws_what_a_full_window_draws():
    g = torch.Generator().manual_seed(0)
    qpos = torch.rand(16, 15, generator=g) * 6 - 3
    points = planar_joint_positions(qpos)
    drawn = draw_segments(points, 84, 40.0, 2.0, 1 / 15)
    assert torch.equal(drawn, draw_segments(points, 84, 40.0, 2.0, 3.0))  # a window over the whole image


def test_drawing_in_chunks_draws_what_one_batch_draws(monkeypatch):
    from ddpp_bench.tasks import planar_reach

    points = planar_joint_positions(torch.rand(16, 6, generator=torch.Generator().manual_seed(1)) * 6 - 3)
    monkeypatch.setattr(planar_reach, "CPU_CHUNK_ELEMENTS", 10**9)
    whole = draw_segments(points, 84, 40.0, 2.0, 1 / 6)
    monkeypatch.setattr(planar_reach, "CPU_CHUNK_ELEMENTS", 3 * 6 * 11**2)  # 3 arms a chunk, 1 in the last
    assert torch.equal(whole, draw_segments(points, 84, 40.0, 2.0, 1 / 6))
    assert whole.any(dim=(1, 2)).all()


@pytest.mark.filterwarnings("ignore:.*meta parameter")  # loading values into meta tensors keeps none
@pytest.mark.parametrize("algo", ["duel_ddpp", "bootstrapped_dqn_rnd"])
def test_checkpoint_resumes_onto_another_device(tmp_path, algo):
    from ddpp_bench.config import RunConfig
    from ddpp_bench.run_folder import atomic_torch_save
    from ddpp_bench.run_folder import CHECKPOINT_FORMAT, RunFolder

    cfg = RunConfig(task="PlanarReach6-v1", algo=algo, out_root=tmp_path, resume=True,
                    ddpp=DDPPConfig(batch_size=4, min_steps=1, max_steps=2))
    trained = make_agent(algo, (1, 84, 84), 30, cfg.agent_config(), "cpu", seed=3)
    obs = torch.zeros(2, 1, 84, 84, dtype=torch.uint8)
    trained.act(obs, explore=True)  # advance the generator
    trained.observe(obs, torch.tensor([0, 1]), torch.tensor([-0.5, -0.4]), obs, torch.tensor([False, False]),
                    torch.tensor([True, True]))  # a memory with samples (and masks, RND statistics)
    folder = RunFolder(cfg)
    folder.dir.mkdir(parents=True)
    atomic_torch_save(folder.checkpoint, dict(format=CHECKPOINT_FORMAT, identity=cfg.identity(), iteration=1,
                                              metrics=[dict(iteration=1, samples=150)], wall_seconds=0.0,
                                              agent=trained.state_dict()))
    assert read_checkpoint(folder.checkpoint)["agent"]["generator"].device.type == "cpu"
    elsewhere = make_agent(algo, (1, 84, 84), 30, cfg.agent_config(), META, seed=0)
    assert folder.resume(elsewhere)[0] == 1  # a CUDA agent resumed as a meta one does
    assert torch.equal(elsewhere.generator.get_state(), trained.generator.get_state())
    assert next(elsewhere.net.parameters()).device == META


def test_observations_come_on_the_simulation_device():
    rgb = torch.zeros(2, 84, 84, 3, dtype=torch.uint8)  # as a CUDA render would hand them to a CPU sim
    obs = {"sensor_data": {"cam": {"rgb": rgb}}, "agent": {"qpos": torch.zeros(2, 6)}}
    assert _agent_obs(obs, 1, "pixels", META).device == META
    assert _agent_obs(obs, 3, "pixels", META).shape == (2, 3, 84, 84)
    assert _agent_obs(obs, 1, "joint_angles", META).device == META


@pytest.mark.parametrize("sim, cuda, expected", [("cpu", False, "cpu"), ("cpu", True, "gpu"), ("gpu", True, "gpu")])
def test_render_backend(sim, cuda, expected):
    assert render_backend(sim, cuda) == expected


def test_resolve_backend():
    many = GPU_SIM_MIN_ENVS
    assert resolve_backend("cpu", many, cuda=True, physx_gpu=True) == "cpu"
    assert resolve_backend("auto", many, cuda=False, physx_gpu=False) == "cpu"
    assert resolve_backend("auto", many - 1, cuda=True, physx_gpu=True) == "cpu"
    assert resolve_backend("auto", many, cuda=True, physx_gpu=True) == "gpu"
    assert resolve_backend("gpu", 1, cuda=True, physx_gpu=True) == "gpu"
    with pytest.raises(ValueError, match="sim_backend"):
        resolve_backend("cuda", 1)


def test_gpu_backend_without_physx_gpu_says_so_in_one_line(capsys):
    library = physx_gpu_library()
    assert library.name == "libPhysXGpu_64.so" and library.parent.parent.name == "physx"
    with pytest.raises(BackendUnavailable) as err:
        resolve_backend("gpu", 1, cuda=True, physx_gpu=False)
    message = str(err.value)
    assert "\n" not in message and str(library) in message and "linux-so.zip" in message
    with pytest.raises(BackendUnavailable, match="needs a CUDA device"):
        resolve_backend("gpu", 1, cuda=False)
    assert resolve_backend("auto", GPU_SIM_MIN_ENVS, cuda=True, physx_gpu=False) == "cpu"
    said = capsys.readouterr().err
    assert said.count("\n") == 1 and "the CPU backend" in said and library.name in said


def test_the_machine_is_named_without_proc_cpuinfo(monkeypatch):
    import ddpp_bench.machine as machine_module

    def unreadable(self, *args, **kwargs):
        raise OSError("no /proc here")

    monkeypatch.setattr(machine_module.Path, "read_text", unreadable)
    assert machine_module.device_name("cpu").endswith("cores)")
    assert machine_module.machine("cpu")["cpu_isa_flags"] == []


def test_a_machine_is_labelled_with_the_instruction_set_its_kernels_ran():
    from ddpp_bench.machine import machine
    from ddpp_bench.run_record import machine_label as label, recorded_device_isa

    def machine_label(info):
        return label(*recorded_device_isa(dict(machine=info)))

    # one model name, two instruction sets: the runs of each repeat bit for bit only among themselves
    epyc = dict(device="AMD EPYC (2 cores)", cpu="AMD EPYC (2 cores)")
    assert machine_label(epyc | dict(torch_cpu_capability="AVX2")) == "AMD EPYC (2 cores), AVX2"
    assert machine_label(epyc | dict(torch_cpu_capability="AVX512")) == "AMD EPYC (2 cores), AVX512"
    assert machine_label(epyc) == "AMD EPYC (2 cores)"  # a record without it names the device only
    assert machine_label(dict(epyc, device="NVIDIA H100 80GB HBM3", torch_cpu_capability="AVX512")) == "NVIDIA H100 80GB HBM3"
    here = machine("cpu")
    assert machine_label(here) == f"{here['cpu']}, {here['torch_cpu_capability']}"

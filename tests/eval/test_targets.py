"""3D targets: the spatial cable's settled equilibrium under gravity on a raised clamp."""
import dataclasses

import mujoco
import numpy as np
import pytest

from dlo_jax.config import (CableConfig, ConfigError, ControllerConfig, EvalConfig,
                            RepresentationConfig, SimConfig)
from dlo_jax.eval import targets
from dlo_jax.sim import tcp_path
from dlo_jax.sim.model import build_model, capsule_centers, chain

# soft and lightly damped so that gravity bends the 6 cm cable by millimetres and it
# settles in seconds (relaxation d / (EI/L) = 0.5 s)
SIM = SimConfig(model="spatial", gravity=9.81, clamp_height=0.01, backend="mujoco",
                cable=CableConfig(n_capsules=6, length=0.06, damping=0.001, youngs_modulus=4e4,
                                  shear_modulus=1e4))
REP = RepresentationConfig(n_nodes=2, stride=2, offset=1)
POSE = (0.02, 0.005, 0.155, 0.3)
CTRL = ControllerConfig(x_bounds=(0.0, 0.04), y_bounds=(-0.02, 0.02), z_bounds=(0.14, 0.17))


@pytest.fixture(scope="module")
def target():
    return targets.spatial_equilibrium(SIM, POSE, REP, CTRL)


def test_the_3d_target_is_at_rest_gripped_and_clamped(target):
    ch = chain(SIM)
    m = build_model(SIM)
    d = mujoco.MjData(m)
    d.qpos[:] = target.qpos
    d.mocap_pos[0], d.mocap_quat[0] = POSE[:3], tcp_path.mocap_quat(POSE[3])
    start = capsule_centers(d.qpos.copy(), ch)
    for _ in range(1000):  # one more second, from rest, in C MuJoCo
        mujoco.mj_step(m, d)
    moved = np.linalg.norm(capsule_centers(d.qpos.copy(), ch) - start, axis=-1).max()
    assert moved < 2 * targets.SETTLE_TOL
    assert target.settle_time_s < targets.MAX_SETTLE_TIME and target.remaining_motion_mm <= 0.1
    np.testing.assert_allclose(target.capsules[0], POSE[:3], atol=1e-3)  # the grip held
    np.testing.assert_allclose(target.capsules[-1], ch.clamp_center, atol=1e-9)  # the platform
    assert target.nodes.shape == (1, 2, 3)
    np.testing.assert_allclose(target.nodes[0], target.capsules[REP.node_indices()], atol=1e-7)
    np.testing.assert_array_equal(target.pose[0], POSE)
    # gravity pulled it below the straight line from the TCP up to the clamp
    line = np.linspace(target.capsules[0], target.capsules[-1], 6)
    assert (target.capsules[1:-1, 2] < line[1:-1, 2] - 2e-3).all()


def test_3d_poses_the_controller_cannot_command_are_refused():
    with pytest.raises(ConfigError,
                       match=r"eval.u_shape_pose.*z=0.18 is outside controller.z_bounds"):
        targets.spatial_equilibrium(SIM, (0.02, 0.0, 0.18, 0.0), REP, CTRL)
    with pytest.raises(ConfigError, match=r"z=0.16 is outside .*held at sim.tcp_height"):
        targets.check_spatial_pose((0.02, 0.0, 0.16, 0.0), ControllerConfig(), SIM)
    with pytest.raises(ConfigError, match="from the clamp; the cable reaches"):
        targets.check_spatial_pose((-0.02, 0.0, 0.15, 0.0), dataclasses.replace(
            CTRL, x_bounds=(-0.05, 0.05)), SIM)
    targets.check_u_pose(EvalConfig.from_dict({"u_shape_pose": list(POSE)}, SIM), CTRL, SIM)


def test_a_3d_target_equal_to_the_start_is_refused():
    straight = capsule_centers(build_model(SIM).qpos0.copy(), chain(SIM))[REP.node_indices()]
    with pytest.raises(ConfigError, match="its equilibrium is the start's"):
        targets.spatial_equilibrium(SIM, (0.0, 0.0, 0.15, 0.0), REP, CTRL, start=straight,
                                    success_tol=0.002)

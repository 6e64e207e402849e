"""Videos of closed-loop trials: MuJoCo's offscreen renderer, seen from above.

Each control step is one frame: the cable at the recorded joint positions, the TCP (mocap)
at its pose, and the target nodes as red spheres. Frames become a GIF (Pillow, which
matplotlib brings). Without an OpenGL backend (no EGL or OSMesa: set MUJOCO_GL) the
renderer cannot start; ``render_trials`` then says so once and returns no files.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from dlo_jax.sim import tcp_path
from dlo_jax.sim.model import build_model

_warned = False


def render_trials(sim, qpos, tcp, targets, dt: float, run_dir: Path, n: int,
                  size=(480, 480)) -> list[str]:
    """qpos [B, T+1, nq], tcp [B, T+1, 4], targets [B, n_nodes, 2] -> GIF names written."""
    global _warned
    import mujoco

    if n <= 0:
        return []
    import warnings

    m = build_model(sim)
    try:
        with warnings.catch_warnings():  # glfw warns on every call without a display
            warnings.simplefilter("ignore")
            renderer = mujoco.Renderer(m, height=size[1], width=size[0])
    except Exception as e:  # no GL context on this machine
        if not _warned:
            print(f"render: no rendering backend here ({type(e).__name__}: {e}); "
                  "set MUJOCO_GL=egl or osmesa to get videos. Continuing without them.",
                  file=sys.stderr)
            _warned = True
        return []
    from PIL import Image

    d = mujoco.MjData(m)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = (0.25, 0.05, sim.tcp_height)
    cam.distance, cam.elevation, cam.azimuth = 0.9, -90.0, 90.0
    names = []
    for b in range(min(n, len(qpos))):
        frames = []
        for t in range(qpos.shape[1]):
            d.qpos[:] = qpos[b, t]
            d.mocap_pos[0] = tcp[b, t, :3]
            d.mocap_quat[0] = tcp_path.mocap_quat(np.asarray(tcp[b, t, 3]))
            mujoco.mj_forward(m, d)
            renderer.update_scene(d, cam)
            scn = renderer.scene
            for p in targets[b]:
                if scn.ngeom >= scn.maxgeom:
                    break
                mujoco.mjv_initGeom(scn.geoms[scn.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                                    np.array([0.006, 0, 0]), np.array([p[0], p[1], sim.tcp_height]),
                                    np.eye(3).ravel(), np.array([1, 0, 0, 0.6], np.float32))
                scn.ngeom += 1
            frames.append(Image.fromarray(renderer.render()))
        name = f"trial_{b:03d}.gif"
        frames[0].save(run_dir / name, save_all=True, append_images=frames[1:],
                       duration=int(1000 * dt), loop=0)
        names.append(name)
    renderer.close()
    return names

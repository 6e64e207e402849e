"""Videos of closed-loop trials, seen from above, one frame per control step.

MuJoCo's offscreen renderer draws the cable at the recorded joint positions, the TCP
(mocap) at its pose and the target nodes as red spheres. Without an OpenGL backend (no EGL
or OSMesa: set MUJOCO_GL) it cannot start; ``render_trials`` then says so once and draws
the same view with matplotlib instead (capsule centres from the joint positions), so a
CPU-only machine still gets its video. Frames become a GIF (Pillow, which matplotlib brings).
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from dlo_jax.sim import tcp_path
from dlo_jax.sim.model import build_model, capsule_centers, chain

log = logging.getLogger(__name__)

_warned = False


def render_trials(sim, qpos, tcp, targets, dt: float, run_dir: Path, n: int,
                  size=(480, 480)) -> list[str]:
    """qpos [B, T+1, nq], tcp [B, T+1, 4], targets [B, n_nodes, 2 or 3] -> GIF names
    written (2D targets drawn at the TCP's height; the matplotlib fallback is a top view)."""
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
            log.warning(f"render: no MuJoCo rendering backend here ({type(e).__name__}); set "
                        "MUJOCO_GL=egl or osmesa for MuJoCo's renderer. Drawing the videos "
                        "with matplotlib instead.")
            _warned = True
        return _matplotlib_gifs(sim, qpos, tcp, targets, dt, run_dir, n)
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
                                    np.array([0.006, 0, 0]),
                                    np.array([p[0], p[1], p[2] if len(p) > 2 else sim.tcp_height]),
                                    np.eye(3).ravel(), np.array([1, 0, 0, 0.6], np.float32))
                scn.ngeom += 1
            frames.append(Image.fromarray(renderer.render()))
        name = f"trial_{b:03d}.gif"
        frames[0].save(run_dir / name, save_all=True, append_images=frames[1:],
                       duration=int(1000 * dt), loop=0)
        names.append(name)
    renderer.close()
    return names


def _matplotlib_gifs(sim, qpos, tcp, targets, dt: float, run_dir: Path, n: int,
                     max_frames: int = 100) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    ch = chain(sim)
    names = []
    targets = np.asarray(targets)[..., :2]  # a top view
    for b in range(min(n, len(qpos))):
        frames = np.unique(np.linspace(0, qpos.shape[1] - 1, min(max_frames, qpos.shape[1])).astype(int))
        c = capsule_centers(np.asarray(qpos[b, frames], np.float64), ch)[..., :2]  # [F, N, 2]
        fig, ax = plt.subplots(figsize=(4.5, 4.5))
        ax.plot(targets[b, :, 0], targets[b, :, 1], "o", mfc="none", color="C3", label="target")
        (line,) = ax.plot([], [], "-", lw=3, color="C0", label="cable")
        (grip,) = ax.plot([], [], "s", color="k", label="TCP")
        title = ax.set_title("")
        lo = np.minimum(c.reshape(-1, 2).min(0), targets[b].min(0)) - 0.03
        hi = np.maximum(c.reshape(-1, 2).max(0), targets[b].max(0)) + 0.03
        ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), xlabel="x [m]", ylabel="y [m]")
        ax.set_aspect("equal")
        ax.legend(loc="upper left", fontsize=7)

        def draw(k, _b=b, _c=c, _f=frames):
            line.set_data(_c[k, :, 0], _c[k, :, 1])
            grip.set_data([tcp[_b, _f[k], 0]], [tcp[_b, _f[k], 1]])
            title.set_text(f"trial {_b}, t = {_f[k] * dt:.1f} s")
            return line, grip, title

        anim = FuncAnimation(fig, draw, frames=len(frames), blit=False)
        name = f"trial_{b:03d}.gif"
        step_s = dt * (frames[1] - frames[0]) if len(frames) > 1 else dt
        anim.save(run_dir / name, writer=PillowWriter(fps=max(1, round(1 / step_s))))
        plt.close(fig)
        names.append(name)
    return names

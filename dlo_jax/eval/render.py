"""Videos of closed-loop trials, seen from above, one frame per control step.

MuJoCo's offscreen renderer draws the cable at the recorded joint positions, the TCP
(mocap) at its pose and the target nodes as red spheres. Without an OpenGL backend (no EGL
or OSMesa: set MUJOCO_GL) it cannot start; ``render_trials`` then says so once and draws
the same view with matplotlib instead (capsule centres from the joint positions), so a
CPU-only machine still gets its video. Frames become a GIF (Pillow, which matplotlib brings).
With the Panda (``sim.robot=panda``, qpos = the cable's then the arm's) MuJoCo draws the
arm from the side and above; the fallback draws its links seen from above (``arm_links``).
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from dlo_jax import panda_kinematics as pk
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
    if sim.robot == "none":
        cam.lookat[:] = (0.25, 0.05, sim.tcp_height)
        cam.distance, cam.elevation, cam.azimuth = 0.9, -90.0, 90.0
    else:  # from the side and above, the arm behind the cable
        cam.lookat[:] = (0.12, 0.03, sim.tcp_height + 0.05)
        cam.distance, cam.elevation, cam.azimuth = 1.05, -55.0, 120.0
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


def arm_links(arm_q, sim) -> np.ndarray:
    """The Panda's base, joint origins 1-7 and grip point seen from above [..., 9, 2]
    at joint positions [..., 7]."""
    p, _ = pk.joint_frames(arm_q, tuple(sim.robot_base), float(sim.robot_base_yaw))
    base = np.broadcast_to(np.asarray(sim.robot_base, float), p[..., :1, :].shape)
    tip = pk.grip_pose(arm_q, tuple(sim.robot_base), float(sim.robot_base_yaw))[0][..., None, :]
    return np.concatenate([base, p, tip], -2)[..., :2]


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
        links = None
        if sim.robot != "none":  # the arm from above: base, joints 1-7, grip [F, 9, 2]
            links = arm_links(np.asarray(qpos[b, frames, ch.nq:ch.nq + 7], np.float64), sim)
        fig, ax = plt.subplots(figsize=(4.5, 4.5))
        ax.plot(targets[b, :, 0], targets[b, :, 1], "o", mfc="none", color="C3", label="target")
        (arm,) = ax.plot([], [], "-o", lw=6, ms=4, color="0.6", alpha=0.8,
                         label="Panda (from above)" if links is not None else None)
        (line,) = ax.plot([], [], "-", lw=3, color="C0", label="cable")
        (grip,) = ax.plot([], [], "s", color="k", label="TCP")
        title = ax.set_title("")
        pts = c.reshape(-1, 2) if links is None else np.vstack([c.reshape(-1, 2),
                                                                 links.reshape(-1, 2)])
        lo = np.minimum(pts.min(0), targets[b].min(0)) - 0.03
        hi = np.maximum(pts.max(0), targets[b].max(0)) + 0.03
        ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), xlabel="x [m]", ylabel="y [m]")
        ax.set_aspect("equal")
        ax.legend(loc="upper left", fontsize=7)

        def draw(k, _b=b, _c=c, _f=frames, _l=links):
            if _l is not None:
                arm.set_data(_l[k, :, 0], _l[k, :, 1])
            line.set_data(_c[k, :, 0], _c[k, :, 1])
            grip.set_data([tcp[_b, _f[k], 0]], [tcp[_b, _f[k], 1]])
            title.set_text(f"trial {_b}, t = {_f[k] * dt:.1f} s")
            return arm, line, grip, title

        anim = FuncAnimation(fig, draw, frames=len(frames), blit=False)
        name = f"trial_{b:03d}.gif"
        step_s = dt * (frames[1] - frames[0]) if len(frames) > 1 else dt
        anim.save(run_dir / name, writer=PillowWriter(fps=max(1, round(1 / step_s))))
        plt.close(fig)
        names.append(name)
    return names

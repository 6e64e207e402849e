"""The environment layer: the cell (``scene``), the plants (``plant``, ``oracle``), the
tasks' targets (``targets``) and the one place they are chosen (``registry``).

    import dlo_jax.env as E
    env = E.make("u_shape", n_trials=2)     # E.Env(scene, task, plant)

It sits between the simulator (``dlo_jax.sim``) and everything that learns, controls or
evaluates (the layer contract in pyproject.toml).
"""
from dlo_jax.env.registry import Env, Task, make, make_plant, make_task
from dlo_jax.env.scene import Scene

__all__ = ["Env", "Scene", "Task", "make", "make_plant", "make_task"]
